<!-- Grasp test object (extra): a ceramic mug, 82 mm diameter, 100 mm tall, with a handle on +x;
     0.30 kg.  The wall is a ring of 16 boxes (open top), the handle three capsules. -->
<mujoco model="mug">
  <compiler angle="radian"/>
  <default>
    <geom condim="4" friction="0.7 0.005 0.0001" rgba="0.92 0.92 0.88 1" solimp="0.99 0.999 0.001"/>
    <default class="wall">
      <geom type="box" size="0.002 0.00816 0.047" mass="0.011875"/>
    </default>
    <default class="handle">
      <geom type="capsule" size="0.006" mass="0.0167"/>
    </default>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="bottom" type="cylinder" size="0.041 0.00275" pos="0 0 0.00325" mass="0.056"/>
      <!-- two crossed thin box feet, 0.5 mm proud of the base: box-on-box contact rests still where a
           flat cylinder face jitters -->
      <geom type="box" size="0.0290 0.0290 0.0015" pos="0 0 0.0015" mass="0.002"/>
      <geom type="box" size="0.0290 0.0290 0.0015" pos="0 0 0.0015" euler="0 0 0.785398" mass="0.002"/>
      <geom class="wall" pos="0.03900 0.00000 0.053" euler="0 0 0.00000"/>
      <geom class="wall" pos="0.03603 0.01492 0.053" euler="0 0 0.39270"/>
      <geom class="wall" pos="0.02758 0.02758 0.053" euler="0 0 0.78540"/>
      <geom class="wall" pos="0.01492 0.03603 0.053" euler="0 0 1.17810"/>
      <geom class="wall" pos="0.00000 0.03900 0.053" euler="0 0 1.57080"/>
      <geom class="wall" pos="-0.01492 0.03603 0.053" euler="0 0 1.96350"/>
      <geom class="wall" pos="-0.02758 0.02758 0.053" euler="0 0 2.35619"/>
      <geom class="wall" pos="-0.03603 0.01492 0.053" euler="0 0 2.74889"/>
      <geom class="wall" pos="-0.03900 0.00000 0.053" euler="0 0 3.14159"/>
      <geom class="wall" pos="-0.03603 -0.01492 0.053" euler="0 0 3.53429"/>
      <geom class="wall" pos="-0.02758 -0.02758 0.053" euler="0 0 3.92699"/>
      <geom class="wall" pos="-0.01492 -0.03603 0.053" euler="0 0 4.31969"/>
      <geom class="wall" pos="0.00000 -0.03900 0.053" euler="0 0 4.71239"/>
      <geom class="wall" pos="0.01492 -0.03603 0.053" euler="0 0 5.10509"/>
      <geom class="wall" pos="0.02758 -0.02758 0.053" euler="0 0 5.49779"/>
      <geom class="wall" pos="0.03603 -0.01492 0.053" euler="0 0 5.89049"/>
      <geom class="handle" fromto="0.042 0 0.082 0.066 0 0.082"/>
      <geom class="handle" fromto="0.066 0 0.082 0.066 0 0.032"/>
      <geom class="handle" fromto="0.066 0 0.032 0.042 0 0.032"/>
    </body>
  </worldbody>
</mujoco>
