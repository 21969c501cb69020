<!-- Grasp test object (extra): a 200 ml juice brick, 63 x 40 x 105 mm, 0.22 kg, with its straw cap. -->
<mujoco model="juice_brick">
  <compiler angle="radian"/>
  <default>
    <geom condim="4" friction="0.6 0.005 0.0001" rgba="0.98 0.6 0.1 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="juice_brick" type="box" size="0.0315 0.02 0.0525" pos="0 0 0.0525" mass="0.215"/>
      <geom name="cap" type="cylinder" size="0.008 0.003" pos="0.018 0 0.108" mass="0.005"
            rgba="0.1 0.5 0.9 1"/>
    </body>
  </worldbody>
</mujoco>
