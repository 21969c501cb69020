<!-- Grasp test object (Fig. 3.14): a small steel hex dumbbell lying on its flats, 110 mm long, bar
     22 mm, heads 56 mm across corners; dense, 0.85 kg.  Each hexagonal head is the union of three
     boxes rotated by 60 degrees about the bar axis (x). -->
<mujoco model="weight">
  <compiler angle="radian"/>
  <default>
    <geom condim="4" friction="0.6 0.005 0.0001" rgba="0.25 0.25 0.28 1" solimp="0.99 0.999 0.001"/>
    <default class="head">
      <geom type="box" size="0.01 0.014 0.02425" mass="0.107"/>
    </default>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="bar" type="cylinder" size="0.011 0.035" pos="0 0 0.02425" zaxis="1 0 0" mass="0.21"
            rgba="0.6 0.6 0.62 1"/>
      <geom class="head" pos="0.045 0 0.02425" euler="0 0 0"/>
      <geom class="head" pos="0.045 0 0.02425" euler="1.047198 0 0"/>
      <geom class="head" pos="0.045 0 0.02425" euler="2.094395 0 0"/>
      <geom class="head" pos="-0.045 0 0.02425" euler="0 0 0"/>
      <geom class="head" pos="-0.045 0 0.02425" euler="1.047198 0 0"/>
      <geom class="head" pos="-0.045 0 0.02425" euler="2.094395 0 0"/>
    </body>
  </worldbody>
</mujoco>
