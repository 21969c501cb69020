<!-- Box object (Fig. 3.26b): a rubber duck, compound: flat base, ellipsoid body, spherical head,
     beak; 105 x 64 x 95 mm, 0.06 kg. -->
<mujoco model="rubber_duck">
  <compiler angle="radian"/>
  <default>
    <geom condim="6" friction="0.9 0.005 0.002" rgba="1.0 0.85 0.1 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom name="base" type="box" size="0.03 0.022 0.003" pos="0 0 0.003" mass="0.01"/>
      <geom name="body" type="ellipsoid" size="0.045 0.032 0.028" pos="0 0 0.031" mass="0.032"/>
      <geom name="head" type="sphere" size="0.022" pos="0.025 0 0.072" mass="0.015"/>
      <geom name="beak" type="ellipsoid" size="0.013 0.01 0.005" pos="0.05 0 0.07" mass="0.003"
            rgba="1.0 0.45 0.05 1"/>
    </body>
  </worldbody>
</mujoco>
