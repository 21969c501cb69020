<!-- Grasp test object (Fig. 3.14): a roll of adhesive tape lying flat, outer diameter 100 mm, inner
     diameter 76 mm, 50 mm wide, 0.15 kg.  MuJoCo geoms are convex, so the annulus is a ring of 16
     boxes whose outer corners touch (tangential half-length = r_out * tan(pi/16)). -->
<mujoco model="tape">
  <compiler angle="radian"/>
  <default>
    <geom type="box" size="0.006 0.00995 0.025" condim="4" friction="0.7 0.005 0.0001" mass="0.009375"
          rgba="0.82 0.78 0.62 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom pos="0.04400 0.00000 0.025" euler="0 0 0.00000"/>
      <geom pos="0.04065 0.01684 0.025" euler="0 0 0.39270"/>
      <geom pos="0.03111 0.03111 0.025" euler="0 0 0.78540"/>
      <geom pos="0.01684 0.04065 0.025" euler="0 0 1.17810"/>
      <geom pos="0.00000 0.04400 0.025" euler="0 0 1.57080"/>
      <geom pos="-0.01684 0.04065 0.025" euler="0 0 1.96350"/>
      <geom pos="-0.03111 0.03111 0.025" euler="0 0 2.35619"/>
      <geom pos="-0.04065 0.01684 0.025" euler="0 0 2.74889"/>
      <geom pos="-0.04400 0.00000 0.025" euler="0 0 3.14159"/>
      <geom pos="-0.04065 -0.01684 0.025" euler="0 0 3.53429"/>
      <geom pos="-0.03111 -0.03111 0.025" euler="0 0 3.92699"/>
      <geom pos="-0.01684 -0.04065 0.025" euler="0 0 4.31969"/>
      <geom pos="0.00000 -0.04400 0.025" euler="0 0 4.71239"/>
      <geom pos="0.01684 -0.04065 0.025" euler="0 0 5.10509"/>
      <geom pos="0.03111 -0.03111 0.025" euler="0 0 5.49779"/>
      <geom pos="0.04065 -0.01684 0.025" euler="0 0 5.89049"/>
    </body>
  </worldbody>
</mujoco>
