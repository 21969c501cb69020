<!-- Box object (Fig. 3.26b): a tennis ball, 67 mm diameter, 0.058 kg; rolling friction (condim 6). -->
<mujoco model="tennis_ball">
  <compiler angle="radian"/>
  <default>
    <geom condim="6" friction="0.9 0.005 0.001" rgba="0.8 0.95 0.2 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="tennis_ball" type="sphere" size="0.0335" pos="0 0 0.0335" mass="0.058"/>
    </body>
  </worldbody>
</mujoco>
