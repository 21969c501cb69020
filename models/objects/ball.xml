<!-- Grasp test object (Fig. 3.14): a rubber ball, 70 mm diameter, 0.12 kg.  condim 6 gives it rolling
     friction so that it comes to rest instead of rolling for ever. -->
<mujoco model="ball">
  <compiler angle="radian"/>
  <default>
    <geom condim="6" friction="0.9 0.005 0.0005" rgba="0.95 0.75 0.1 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="ball" type="sphere" size="0.035" pos="0 0 0.035" mass="0.12"/>
    </body>
  </worldbody>
</mujoco>
