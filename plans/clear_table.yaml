# yaml-language-server: $schema=task.schema.json
task: clear_table
description: >-
  Put every object on the table into a box (Fig. 3.1c): detect the objects on the table, pick one and
  place it in the box, and detect again, until none is left.
inputs:
  table_min: {type: position, default: [0.25, -0.28, 0.74], doc: "lower corner of the table region, clear of the hands at home (m)"}
  table_max: {type: position, default: [0.75, 0.28, 1.05], doc: "upper corner: the table top and 30 cm over it"}
  box_approach: {type: pose, doc: "hand pose above the box's inside, a held object clear of its walls"}
  pick: {type: string, default: nearest, doc: "which object first: nearest | random | largest | highest"}
outcomes: [success, failure]
start: detect
nodes:
  - id: detect
    primitive: detect_objects
    max_visits: 16
    params: {bounds_min: $inputs.table_min, bounds_max: $inputs.table_max, pick: $inputs.pick}
    on: {found: into_box, none_left: success, max_visits: failure, default: failure}
  - id: into_box
    task: pick_and_place
    params:
      object_approach: $nodes.detect.outputs.approach
      approach_waypoints: $nodes.detect.outputs.approach_waypoints
      carry_waypoints: $nodes.detect.outputs.carry_waypoints
      place_approach: $inputs.box_approach
    on: {success: detect, failure: detect}
