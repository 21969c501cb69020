<!-- Box object (Fig. 3.26b): a soup can, 68 mm x 100 mm, 0.40 kg. -->
<mujoco model="soup_can">
  <compiler angle="radian"/>
  <default>
    <geom condim="6" friction="0.5 0.005 0.001" rgba="0.8 0.1 0.1 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="soup_can" type="cylinder" size="0.034 0.04975" pos="0 0 0.05025" mass="0.396"/>
      <!-- two crossed thin box feet, 0.5 mm proud of the base: box-on-box contact rests still where a
           flat cylinder face jitters -->
      <geom type="box" size="0.0240 0.0240 0.0015" pos="0 0 0.0015" mass="0.002"/>
      <geom type="box" size="0.0240 0.0240 0.0015" pos="0 0 0.0015" euler="0 0 0.785398" mass="0.002"/>
    </body>
  </worldbody>
</mujoco>
