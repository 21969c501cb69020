<!-- Grasp test object (Fig. 3.14): a roll of adhesive tape lying flat, outer diameter 70 mm, inner
     diameter 44 mm, 45 mm wide, 0.12 kg.  The chapter gives no dimensions, but both of its grasps took the
     tape 10 times of 10 without error (Sec. 3.4.1: 10/10 on eight objects, the speaker and the weight
     being the hard ones), so its roll fit the open Barrett hand; ours has 8.2 cm between the open
     fingers' inner faces, and a 100 mm roll (this model until Dec. 22) failed every trial.  MuJoCo geoms
     are convex, so the annulus is a ring of 16 boxes whose outer corners touch (tangential half-length =
     r_out * tan(pi/16)). -->
<mujoco model="tape">
  <compiler angle="radian"/>
  <default>
    <geom type="box" size="0.0065 0.00696 0.0225" condim="4" friction="0.7 0.005 0.0001" mass="0.007500"
          rgba="0.82 0.78 0.62 1" solimp="0.99 0.999 0.001"/>
  </default>
  <worldbody>
    <body name="obj">
      <freejoint name="obj"/>
      <geom pos="0.02850 0.00000 0.0225" euler="0 0 0.00000"/>
      <geom pos="0.02633 0.01091 0.0225" euler="0 0 0.39270"/>
      <geom pos="0.02015 0.02015 0.0225" euler="0 0 0.78540"/>
      <geom pos="0.01091 0.02633 0.0225" euler="0 0 1.17810"/>
      <geom pos="0.00000 0.02850 0.0225" euler="0 0 1.57080"/>
      <geom pos="-0.01091 0.02633 0.0225" euler="0 0 1.96350"/>
      <geom pos="-0.02015 0.02015 0.0225" euler="0 0 2.35619"/>
      <geom pos="-0.02633 0.01091 0.0225" euler="0 0 2.74889"/>
      <geom pos="-0.02850 0.00000 0.0225" euler="0 0 3.14159"/>
      <geom pos="-0.02633 -0.01091 0.0225" euler="0 0 3.53429"/>
      <geom pos="-0.02015 -0.02015 0.0225" euler="0 0 3.92699"/>
      <geom pos="-0.01091 -0.02633 0.0225" euler="0 0 4.31969"/>
      <geom pos="-0.00000 -0.02850 0.0225" euler="0 0 4.71239"/>
      <geom pos="0.01091 -0.02633 0.0225" euler="0 0 5.10509"/>
      <geom pos="0.02015 -0.02015 0.0225" euler="0 0 5.49779"/>
      <geom pos="0.02633 -0.01091 0.0225" euler="0 0 5.89049"/>
    </body>
  </worldbody>
</mujoco>
