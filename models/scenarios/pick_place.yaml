description: >-
  Pick and place (Fig. 3.1b): one object at a random pose on the table and a free target area of
  the table, clear of it, where the object is to be placed.
objects:
  - kind: juice_brick
    region: table
target_area:
  size: [0.16, 0.16]
  region: table
