<!-- Grasp test object (Fig. 3.14): an aerosol spray can, 65 mm diameter, 205 mm tall with its
     actuator cap, 0.33 kg (partly full). -->
<mujoco model="spray_can">
  <compiler angle="radian"/>
  <default>
    <geom condim="4" friction="0.5 0.005 0.0001" rgba="0.2 0.45 0.8 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="body" type="cylinder" size="0.0325 0.08475" pos="0 0 0.08525" mass="0.286"/>
      <!-- two crossed thin box feet, 0.5 mm proud of the base: box-on-box contact rests still where a
           flat cylinder face jitters -->
      <geom type="box" size="0.0230 0.0230 0.0015" pos="0 0 0.0015" mass="0.002"/>
      <geom type="box" size="0.0230 0.0230 0.0015" pos="0 0 0.0015" euler="0 0 0.785398" mass="0.002"/>
      <geom name="dome" type="cylinder" size="0.026 0.006" pos="0 0 0.176" mass="0.01"
            rgba="0.75 0.75 0.78 1"/>
      <geom name="cap" type="cylinder" size="0.018 0.0115" pos="0 0 0.1935" mass="0.025"
            rgba="0.95 0.95 0.95 1"/>
      <geom name="nozzle" type="box" size="0.006 0.004 0.003" pos="0.014 0 0.2" mass="0.005"
            rgba="0.95 0.95 0.95 1"/>
    </body>
  </worldbody>
</mujoco>
