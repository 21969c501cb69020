<!-- Grasp test object (Fig. 3.14): a small desk stapler, thin: a base bar and a top bar joined by the
     hinge block at the back, 120 x 32 x 32 mm, 0.22 kg.  Rigid (the stapling joint is not modelled). -->
<mujoco model="stapler">
  <compiler angle="radian"/>
  <default>
    <geom type="box" condim="4" friction="0.5 0.005 0.0001" rgba="0.15 0.15 0.17 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="base" size="0.06 0.016 0.006" pos="0 0 0.006" mass="0.11"/>
      <geom name="top" size="0.055 0.014 0.007" pos="0.005 0 0.025" mass="0.08"
            rgba="0.75 0.1 0.1 1"/>
      <geom name="hinge" size="0.008 0.014 0.0065" pos="-0.052 0 0.0185" mass="0.03"/>
    </body>
  </worldbody>
</mujoco>
