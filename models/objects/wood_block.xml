<!-- Grasp test object (Fig. 3.14): a pine block 90 x 60 x 45 mm (density ~550 kg/m^3), 0.13 kg. -->
<mujoco model="wood_block">
  <compiler angle="radian"/>
  <default>
    <geom condim="4" friction="0.6 0.005 0.0001" rgba="0.76 0.56 0.33 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="wood_block" type="box" size="0.045 0.03 0.0225" pos="0 0 0.0225" mass="0.13"/>
    </body>
  </worldbody>
</mujoco>
