<!-- Box object (Fig. 3.26b): a kitchen sponge, 90 x 60 x 30 mm, 0.02 kg, high friction. -->
<mujoco model="sponge">
  <compiler angle="radian"/>
  <default>
    <geom condim="6" friction="1.0 0.01 0.001" rgba="0.95 0.9 0.2 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="sponge" type="box" size="0.045 0.03 0.015" pos="0 0 0.015" mass="0.02"/>
    </body>
  </worldbody>
</mujoco>
