# yaml-language-server: $schema=task.schema.json
task: empty_box
description: >-
  Take every object out of a box (Fig. 3.24): an approach vector into the box by one of Sec. 3.4.3's
  strategies, pick the object there and put it down outside, and again, until the strategy finds no object
  left (vision: no cluster; exploration: a whole sweep without a contact; random never ends by itself: a
  supervisor stops it, or max_attempts).
inputs:
  box_min: {type: position, doc: "lower corner of the box's inside (base frame, m): its floor"}
  box_max: {type: position, doc: "upper corner: the walls' top, and a little over it"}
  place_approach: {type: pose, doc: "hand pose above where the objects go, clear of the box"}
  park: {type: pose, doc: "hand pose out of the camera's view of the box, where the hand waits while it looks: high
                          over where the objects go (at place_approach an empty hand met the objects put down)"}
  walls: {type: list, default: [], doc: "the box's walls as transport obstacles ({type: box, center, half_size})"}
  strategy: {type: string, default: vision, doc: "approach vectors (Sec. 3.4.3): vision | random | exploration"}
  pick: {type: string, default: random, doc: "vision: which object first: random | nearest | largest | highest"}
  seed: {type: integer, default: 0, doc: "seed of the random draws"}
  over_z: {type: number, default: 0.0,
           doc: "approach with the fingertips no lower than this (base z, m): the walls' top and a margin;
                 the blind strategies start their approaches there"}
  floor_z: {type: any, default: null, doc: "the box floor's height (base z, m); exploration needs it"}
  error: {type: string, default: none, doc: "the chapter's approach error added: none | sec_3_4_1 | sec_3_4_2"}
  max_attempts: {type: integer, default: 24,
                 doc: "approach vectors before the plan fails (vision: five objects and room for failed
                       attempts: with 16, seed 0 had 4 out by the 9th and spent the last 7 on the toy
                       hammer, Dec. 2026; the chapter's blind strategies averaged 30 attempts for five
                       objects)"}
outcomes: [success, failure]
start: look
nodes:
  - id: look
    primitive: approach_vector
    max_visits: $inputs.max_attempts
    # the waypoint 20 cm over the approach keeps the fingertips above the walls on the way in and out; the
    # objects where the last grasps failed (where the back-offs out of them began; the look remembers three)
    # are taken last: a still world fails the same grasp the same way (one object missed 16 looks running,
    # three others left, Dec. 2026).  With that memory every look prefers an object with room (clear_first
    # 1.0): a quarter of the looks taking the first drawn, room or not, was the primitive's own way out of
    # the loop, and its F3 then landed on a neighbour's top (run 05, Dec. 2026).  Exploration goes over
    # where a push left the object, once, rather than sweep: its rows push a light object back to a wall
    params: {strategy: $inputs.strategy, bounds_min: $inputs.box_min, bounds_max: $inputs.box_max,
             pick: $inputs.pick, seed: $inputs.seed, above_m: 0.2, top_m: $inputs.over_z,
             floor_z_m: $inputs.floor_z, error: $inputs.error, timeout_s: 300.0, push_cornered: true,
             avoid_position: $nodes.back_off.outputs.start_position | null,
             avoid_earlier: "$nodes.look.outputs.avoided | []", clear_first: 1.0,
             pushed_to: $nodes.push.outputs.end_pose | null, pushed_seen: $nodes.look.outputs.pushed_seen | null}
    on: {found: take_out, cornered: to_push, none_left: success, max_visits: failure, default: failure}
  # vision: an object in a corner, where every approach puts an open finger on a wall's top (a tennis
  # ball: 16 grasps of 16, Dec. 2026), or along a wall with no grasp across it (a toy hammer), its way to the
  # middle clear of the others; exploration: an object felt beyond where the open hand fits (a sponge in a
  # corner: 12 looks running, never held, Dec. 25): the hook's straight finger on its top rolls or slides it
  # toward the box's middle, then the hand gets out and looks again.  Five pushes in a run at most (one for
  # each object), then the grasp
  - id: to_push
    primitive: transport
    max_visits: 5
    params: {target: $nodes.look.outputs.push_above, obstacles: $inputs.walls, planner_clearance_m: 0.0}
    on: {success: push, max_visits: take_out, default: climb_out}
  - id: push
    primitive: slide
    # (the slide test's: the hook's other fingers 0.3 closed, 1 cm/s in the 5-9 N band)
    params: {approach: $nodes.look.outputs.push_approach, target_position: $nodes.look.outputs.push_target,
             aperture: 0.3, target_velocity_m_s: 0.01, timeout_s: 40.0}
    on: {default: lift_off}
  # off the object before the hand opens: the release backs off at 1 mm/s while the finger still presses,
  # and the pressed finger's bend (1-1.5 cm) outlasted its 10 s (three times of three over the bus, Dec. 2026)
  - id: lift_off
    primitive: explore  # a guarded move straight up, out of the press
    params: {direction: [0, 0, 1], velocity_m_s: 0.02, max_distance_m: 0.05, force_threshold_n: 50.0,
             tactile_threshold_n: 50.0, tactile_from_start: true}
    on: {default: push_let_go}
  # open and get out as after a failed grasp (let_go, back_off), by nodes of the push's own: the look's memory
  # of where the last grasps failed reads back_off's start, and a push is not a failed grasp (the pushed
  # object, now clear of the walls, would be taken last)
  - id: push_let_go
    primitive: release
    params: &let_go {timeout_s: 10.0}
    on: {default: push_back_off}
  - id: push_back_off
    primitive: explore
    params: &back_off {direction: [0, 0, 1], velocity_m_s: 0.05, max_distance_m: 0.15, force_threshold_n: 20.0,
                       tactile_threshold_n: 50.0, tactile_from_start: true}
    on: {default: out_of_view}
  - id: take_out
    task: pick_and_place
    params:
      object_approach: $nodes.look.outputs.approach
      approach_waypoints: $nodes.look.outputs.approach_waypoints
      carry_waypoints: $nodes.look.outputs.carry_waypoints
      place_approach: $inputs.place_approach
      obstacles: $inputs.walls
      grasp_preshape: $nodes.look.outputs.preshape  # pinch: a flat object by a wall, along its length
      # the planner models the fingers open (qpos0), wider than around an object: a grasp near a wall then
      # starts the carry "within 1 cm" of the wall (measured: 1 mm), though the closed fingers are clear of it
      carry_clearance_m: 0.0
      grasp_max_alignments: 3  # measured: 10 corrections took the hand 4 to 7 cm sideways, onto a wall
      carry_force_threshold_n: 30.0  # measured: 15.6 N lifting a ball whose fingers rub on a wall
      # straight up to over the approach first: the planner models the fingers open and no held object, so it
      # refused starts low in the box ("within the clearance"), and its joint paths need not lift straight
      carry_online_legs: 1
    on: {success: look, failure: let_go}
  # a failed attempt leaves the hand down in the box, where perception would see it, perhaps with a finger
  # caught on a wall or an object still held: open the hand, get out, then look again
  - id: let_go
    primitive: release
    # the hand opens in 2 s; one that has not in 10 has a finger caught (measured: 60 s to the timeout, twice
    # in one run), which waiting does not free: the back-off and the climb out do
    params: *let_go
    on: {default: back_off}
  # (its force threshold well over what the 5 cm/s start reads on the wrist, ~3 N: it stops only on a real
  # collision, and a hand left within the planner's clearance of a wall or the table gets clear of it first;
  # the pads count from their start: F2 reading 94 N after a hold lost, the move up stopped where it began
  # and the ways out after it met 50 and 75 N, ending the run with 2 objects left, Dec. 21)
  - id: back_off
    primitive: explore  # a guarded move straight up
    params: *back_off
    on: {no_contact: out_of_view, default: out_of_view}
  # by the pose high over the object, where the hand clears the walls
  - id: out_of_view
    primitive: transport
    params: {target: $inputs.park, waypoints: $nodes.look.outputs.carry_waypoints, obstacles: $inputs.walls,
             planner_clearance_m: 0.0}  # as the carry's
    on: {success: look, default: climb_out}
  # the way out failed: the planner refused a start it models within a wall's clearance (its fingers open), or
  # the path met a wall or an object.  The on-line controller alone takes the hand straight up to over the
  # approach, the way it came in, then out again; a bound, or a climb that fails too, ends the plan
  - id: climb_out
    primitive: transport
    max_visits: $inputs.max_attempts
    # (a finger caught under an object read 30.1 N lifting it: it comes up with the hand, or slips off)
    params: {target: $nodes.look.outputs.above, use_planner: false, force_threshold_n: 50.0}
    on: {success: out_of_view, default: to_centre, max_visits: failure}
  # the climb met a wall (or stalled on it): a finger caught on it, or pressed against it, drags up it (measured: 51 N and 84 N,
  # each ending a run with objects left).  Up and inward to over the box's middle leaves the wall, whichever
  # it is; from there the way out again
  - id: to_centre
    primitive: transport
    max_visits: $inputs.max_attempts
    params: {target: $nodes.look.outputs.over_centre, use_planner: false, force_threshold_n: 50.0}
    on: {success: out_of_view, default: failure, max_visits: failure}
