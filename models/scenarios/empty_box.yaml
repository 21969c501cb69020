description: >-
  Emptying a box (Sec. 3.4.3, Fig. 3.26b): an open box of known pose and size at the centre of the
  table reach, with five household objects of primitive and compound shapes dropped inside at random,
  clear of the walls, stacked when the floor has no room.  Objects are dropped in file order, round
  ones last so that nothing is stacked on them.
clearance: 0.01
box:
  inner_size: [0.30, 0.22, 0.10]
  wall: 0.01
  offset: [0.0, 0.0]
  yaw: 0.0
objects:
  - {kind: soup_can, region: box}
  - {kind: sponge, region: box}
  - {kind: toy_hammer, region: box}
  - {kind: rubber_duck, region: box}
  - {kind: tennis_ball, region: box}
