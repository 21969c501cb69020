description: >-
  Robust grasp validation (Sec. 3.4.1, Fig. 3.14): a small speaker (asymmetric and thin) alone at a random position and yaw
  on the table, within the reach of a top grasp.
objects:
  - kind: speaker
    region: table
