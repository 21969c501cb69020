<!-- Grasp test object (Fig. 3.14): a small desktop speaker, thin and asymmetric: a 40 x 70 x 110 mm
     enclosure with a heavy woofer magnet low on its front face and a tweeter above it, so the centre of
     mass sits forward of and below the box centre; 0.40 kg. -->
<mujoco model="speaker">
  <compiler angle="radian"/>
  <default>
    <geom condim="4" friction="0.6 0.005 0.0001" rgba="0.1 0.1 0.1 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="box" type="box" size="0.02 0.035 0.055" pos="0 0 0.055" mass="0.24"/>
      <geom name="woofer" type="cylinder" size="0.025 0.005" pos="0.025 0 0.04" zaxis="1 0 0"
            mass="0.13" rgba="0.35 0.35 0.38 1"/>
      <geom name="tweeter" type="cylinder" size="0.011 0.004" pos="0.024 0 0.088" zaxis="1 0 0"
            mass="0.02" rgba="0.6 0.6 0.62 1"/>
      <geom name="knob" type="cylinder" size="0.006 0.005" pos="-0.025 0.02 0.09" zaxis="1 0 0"
            mass="0.01" rgba="0.7 0.7 0.7 1"/>
    </body>
  </worldbody>
</mujoco>
