description: >-
  Robust grasp validation (Sec. 3.4.1, Fig. 3.14): a stapler (thin) alone at a random position and yaw
  on the table, within the reach of a top grasp.
objects:
  - kind: stapler
    region: table
