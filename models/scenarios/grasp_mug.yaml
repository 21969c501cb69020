description: >-
  Robust grasp validation (Sec. 3.4.1, Fig. 3.14): a mug with a handle alone at a random position and yaw
  on the table, within the reach of a top grasp.
objects:
  - kind: mug
    region: table
