description: >-
  Robust grasp validation (Sec. 3.4.1, Fig. 3.14): a juice brick alone at a random position and yaw
  on the table, within the reach of a top grasp.
objects:
  - kind: juice_brick
    region: table
