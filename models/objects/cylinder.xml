<!-- Grasp test object (Fig. 3.14): a plastic cylinder container, 70 mm x 120 mm, 0.25 kg.
     Convention of every object file: one top-level body "obj" with a freejoint "obj", its origin at the
     bottom centre of a stable resting pose, z up (bottles add a free body "cap").  add_objects renames
     these obj_<instance> (cap_<instance>) and prefixes every other name with "<instance>/".
     Every object's geoms use solimp "0.99 0.999 0.001" (stiffer than MuJoCo's default), so that
     objects resting on each other, e.g. stacked in the box, do not creep. -->
<mujoco model="cylinder">
  <compiler angle="radian"/>
  <default>
    <geom condim="4" friction="0.8 0.005 0.0001" rgba="0.85 0.15 0.12 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="cylinder" type="cylinder" size="0.035 0.05975" pos="0 0 0.06025" mass="0.246"/>
      <!-- two crossed thin box feet, 0.5 mm proud of the base: box-on-box contact rests still where a
           flat cylinder face jitters -->
      <geom type="box" size="0.0247 0.0247 0.0015" pos="0 0 0.0015" mass="0.002"/>
      <geom type="box" size="0.0247 0.0247 0.0015" pos="0 0 0.0015" euler="0 0 0.785398" mass="0.002"/>
    </body>
  </worldbody>
</mujoco>
