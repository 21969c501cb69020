# yaml-language-server: $schema=task.schema.json
task: empty_box
description: >-
  Take every object out of a box (Fig. 3.24): look into the box, pick the object perception chose and
  put it down outside, and look again, until perception reports no object left.
inputs:
  box_min: {type: position, doc: "lower corner of the box's inside (base frame, m): its floor"}
  box_max: {type: position, doc: "upper corner: the walls' top, and a little over it"}
  place_approach: {type: pose, doc: "hand pose above where the objects go, clear of the box"}
  walls: {type: list, default: [], doc: "the box's walls as transport obstacles ({type: box, center, half_size})"}
  pick: {type: string, default: random, doc: "which object first: random | nearest | largest | highest"}
  seed: {type: integer, default: 0, doc: "seed of a random pick"}
outcomes: [success, failure]
start: look
nodes:
  - id: look
    primitive: detect_objects
    max_visits: 16  # five objects, and room for failed attempts; then the plan fails
    # the waypoint 20 cm over the approach keeps the fingertips above the walls on the way in and out
    params: {bounds_min: $inputs.box_min, bounds_max: $inputs.box_max, pick: $inputs.pick, seed: $inputs.seed,
             above_m: 0.2}
    on: {found: take_out, none_left: success, max_visits: failure, default: failure}
  - id: take_out
    task: pick_and_place
    params:
      object_approach: $nodes.look.outputs.approach
      approach_waypoints: $nodes.look.outputs.approach_waypoints
      carry_waypoints: $nodes.look.outputs.carry_waypoints
      place_approach: $inputs.place_approach
      obstacles: $inputs.walls
    on: {success: look, failure: back_off}
  # a failed attempt leaves the hand down in the box, where perception would see it: out, then look again
  - id: back_off
    primitive: explore  # a guarded move straight up
    params: {direction: [0, 0, 1], velocity_m_s: 0.05, max_distance_m: 0.25, tactile_threshold_n: 50.0}
    on: {no_contact: out_of_view, default: out_of_view}
  - id: out_of_view
    primitive: transport
    params: {target: $inputs.place_approach, obstacles: $inputs.walls}
    on: {success: look, default: failure}
