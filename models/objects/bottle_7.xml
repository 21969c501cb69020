<!-- Bottle 7 (Fig. 3.17): a wide peanut butter jar, 84 mm x 119 mm, 0.37 kg.
     Cap: 52 mm diameter, 20 mm tall, 12 g; thread pitch 4.5 mm, 1.25 turns to free (it
     rises 5.62 mm); thread friction 0.080 N m.  Unscrewing is a positive rotation about the
     bottle's +z axis (counter-clockwise seen from above).

     The screw mechanism (common/caps.py): a hidden nut body, child of the bottle, has a hinge and a
     slide joint along the neck axis coupled by a tendon equality (rise = pitch / 2pi * angle); the
     hinge's frictionloss is the torque needed to turn the cap.  The visible cap is a free body welded
     to the nut; once the hinge angle passes cap_turns * 2pi, CapMechanism.step deactivates the weld
     and the cap rests on the nut's thread crest (which has risen out of the neck with it), its skirt
     around the crest, free to be lifted away.  Stiff solref/solimp on the weld, the thread and the
     friction keep a light cap from creeping.
     A cylindrical bottle stands on two crossed thin box feet (an octagon inscribed in its base,
     0.5 mm proud of it): box-on-box contact rests still where a flat cylinder face jitters. -->
<mujoco model="bottle_7">
  <compiler angle="radian"/>
  <default>
    <geom condim="4" friction="0.7 0.005 0.0001" solimp="0.99 0.999 0.001" rgba="0.7 0.5 0.3 1"/>
    <default class="skirt">
      <geom type="box" size="0.00075 0.01077 0.00600" mass="0.00060" friction="1.0 0.01 0.0001"
            rgba="0.9 0.2 0.1 1"/>
    </default>
  </default>
  <custom>
    <numeric name="cap_turns" data="1.25"/>
  </custom>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="body" type="cylinder" size="0.0420 0.0473" pos="0 0 0.0478" mass="0.3500"/>
      <geom type="box" size="0.0297 0.0297 0.0015" pos="0 0 0.0015" mass="0.002"/>
      <geom type="box" size="0.0297 0.0297 0.0015" pos="0 0 0.0015" euler="0 0 0.785398" mass="0.002"/>
      <geom name="neck" type="cylinder" size="0.0235 0.0075" pos="0 0 0.1025" mass="0.0100"/>
      <body name="nut" pos="0 0 0.1105">
        <joint name="nut_hinge" type="hinge" axis="0 0 1" range="0 7.9540" frictionloss="0.0800"
               damping="0.00400" armature="0.0002" solreffriction="0.004 1" solimpfriction="0.99 0.999 0.001"
               solreflimit="0.004 1" solimplimit="0.99 0.999 0.001"/>
        <joint name="nut_slide" type="slide" axis="0 0 1"/>
        <geom name="nut_thread" type="cylinder" size="0.0230 0.0043" pos="0 0 -0.0043" mass="0.02"/>
      </body>
    </body>
    <body name="cap" pos="0 0 0.1105">
      <freejoint name="cap"/>
      <geom name="cap" type="cylinder" size="0.0260 0.0040" pos="0 0 0.0040" mass="0.0072"
            friction="1.0 0.01 0.0001" rgba="0.9 0.2 0.1 1"/>
      <geom class="skirt" pos="0.02525 0.00000 -0.00600" euler="0 0 0.00000"/>
      <geom class="skirt" pos="0.01785 0.01785 -0.00600" euler="0 0 0.78540"/>
      <geom class="skirt" pos="0.00000 0.02525 -0.00600" euler="0 0 1.57080"/>
      <geom class="skirt" pos="-0.01785 0.01785 -0.00600" euler="0 0 2.35619"/>
      <geom class="skirt" pos="-0.02525 0.00000 -0.00600" euler="0 0 3.14159"/>
      <geom class="skirt" pos="-0.01785 -0.01785 -0.00600" euler="0 0 3.92699"/>
      <geom class="skirt" pos="-0.00000 -0.02525 -0.00600" euler="0 0 4.71239"/>
      <geom class="skirt" pos="0.01785 -0.01785 -0.00600" euler="0 0 5.49779"/>
    </body>
  </worldbody>
  <tendon>
    <!-- The thread: length = slide - pitch / (2 pi) * hinge, held at 0 by the equality below.  A tendon
         rather than a joint equality because MuJoCo sizes a tendon constraint's softness from its exact
         inverse inertia, so the light nut stays stiffly on its thread. -->
    <fixed name="cap_thread">
      <joint joint="nut_slide" coef="1"/>
      <joint joint="nut_hinge" coef="-0.00071620"/>
    </fixed>
  </tendon>
  <equality>
    <weld name="cap_weld" body1="cap" body2="nut" solref="0.004 1" solimp="0.99 0.999 0.001"/>
    <tendon name="cap_thread" tendon1="cap_thread" solref="0.004 1" solimp="0.99 0.999 0.001"/>
  </equality>
</mujoco>
