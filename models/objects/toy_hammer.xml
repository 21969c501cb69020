<!-- Box object (Fig. 3.26b): a wooden toy hammer lying on its side, compound: a 24 mm handle and a
     30 x 70 x 24 mm head, 120 mm long overall, 0.09 kg. -->
<mujoco model="toy_hammer">
  <compiler angle="radian"/>
  <default>
    <geom condim="6" friction="0.6 0.005 0.001" rgba="0.3 0.6 0.25 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="handle" type="capsule" size="0.012" fromto="-0.048 0 0.012 0.03 0 0.012"
            mass="0.04" rgba="0.8 0.65 0.4 1"/>
      <geom name="head" type="box" size="0.015 0.035 0.012" pos="0.045 0 0.012" mass="0.05"/>
    </body>
  </worldbody>
</mujoco>
