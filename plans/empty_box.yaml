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
  over_z: {type: number, default: 0.0,
           doc: "approach with the fingertips no lower than this (base z, m): the walls' top and a margin"}
outcomes: [success, failure]
start: look
nodes:
  - id: look
    primitive: detect_objects
    max_visits: 16  # five objects, and room for failed attempts; then the plan fails
    # the waypoint 20 cm over the approach keeps the fingertips above the walls on the way in and out
    params: {bounds_min: $inputs.box_min, bounds_max: $inputs.box_max, pick: $inputs.pick, seed: $inputs.seed,
             above_m: 0.2, over_z_m: $inputs.over_z}
    on: {found: take_out, none_left: success, max_visits: failure, default: failure}
  - id: take_out
    task: pick_and_place
    params:
      object_approach: $nodes.look.outputs.approach
      approach_waypoints: $nodes.look.outputs.approach_waypoints
      carry_waypoints: $nodes.look.outputs.carry_waypoints
      place_approach: $inputs.place_approach
      obstacles: $inputs.walls
      # the planner models the fingers open (qpos0), wider than around an object: a grasp near a wall then
      # starts the carry "within 1 cm" of the wall (measured: 1 mm), though the closed fingers are clear of it
      carry_clearance_m: 0.0
      grasp_max_alignments: 3  # measured: 10 corrections took the hand 4 to 7 cm sideways, onto a wall
      carry_force_threshold_n: 30.0  # measured: 15.6 N lifting a ball whose fingers rub on a wall
    on: {success: look, failure: let_go}
  # a failed attempt leaves the hand down in the box, where perception would see it, perhaps with a finger
  # caught on a wall or an object still held: open the hand, get out, then look again
  - id: let_go
    primitive: release
    on: {default: back_off}
  # (its force threshold well over what the 5 cm/s start reads on the wrist, ~3 N: it stops only on a real
  # collision, and a hand left within the planner's clearance of a wall or the table gets clear of it first)
  - id: back_off
    primitive: explore  # a guarded move straight up
    params: {direction: [0, 0, 1], velocity_m_s: 0.05, max_distance_m: 0.15, force_threshold_n: 20.0,
             tactile_threshold_n: 50.0}
    on: {no_contact: out_of_view, default: out_of_view}
  # by the pose high over the object, where the hand clears the walls
  - id: out_of_view
    primitive: transport
    params: {target: $inputs.place_approach, waypoints: $nodes.look.outputs.carry_waypoints, obstacles: $inputs.walls,
             planner_clearance_m: 0.0}  # as the carry's
    on: {success: look, default: failure}
