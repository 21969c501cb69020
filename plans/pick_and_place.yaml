# yaml-language-server: $schema=task.schema.json
task: pick_and_place
description: Grasp an object, carry it to a place, put it down and let go (Fig. 3.1b).
inputs:
  object_approach: {type: pose, doc: "hand pose above the object, fingers clear of it (base frame, m, wxyz)"}
  place_approach: {type: pose, doc: "hand pose above the place, the object clear of the table"}
  approach_waypoints: {type: list, default: [], doc: "hand poses to pass on the way to the object, e.g. one above it"}
  carry_waypoints: {type: list, default: [], doc: "hand poses to pass on the way to the place, e.g. one above the object"}
  obstacles: {type: list, default: [], doc: "known obstacles both transports keep clear of (transport's OBSTACLES)"}
  carry_clearance_m: {type: number, default: 0.01,
                      doc: "the carry's planned path keeps arm and hand this far from obstacles (m; a grasp in a box may
                            end nearer a wall than the transport's default 1 cm)"}
  grasp_max_alignments: {type: integer, default: 10,
                         doc: "the grasp's alignment corrections (1 cm sideways each; in a box they may reach a wall)"}
  grasp_preshape: {type: string, default: default,
                   doc: "the grasp's PREGRASP_TYPE: default is the hand's own preshape (not whatever ran before),
                         none keeps the current one; pinch suits a hand whose finger circle is narrower than the
                         object (the SDH2 on the 7 cm cylinder)"}
  carry_online_legs: {type: integer, default: 0,
                      doc: "the carry's first legs run straight by the on-line controller (transport's
                           online_legs): 1 lifts the object straight up to the first carry waypoint (out of
                           a box), where a planned path might swing it into a wall"}
  carry_force_threshold_n: {type: number, default: 15.0,
                            doc: "the carry's collision threshold (N, transport's FORCE_THRESHOLD): an object lifted
                                  out from among others drags on them"}
outcomes: [success, failure]
start: to_object
nodes:
  - id: to_object
    primitive: transport
    params: {target: $inputs.object_approach, waypoints: $inputs.approach_waypoints, obstacles: $inputs.obstacles}
    on: {success: grasp, collision: failure, default: failure}
  - id: grasp
    primitive: grasp
    params: {approach: $inputs.object_approach, pregrasp_size: 1.0,  # fully open: it fits every hand
             pregrasp_type: $inputs.grasp_preshape, max_alignments: $inputs.grasp_max_alignments}
    on: {success: carry, no_contact: failure, default: failure}
  - id: carry
    primitive: transport
    params: {target: $inputs.place_approach, waypoints: $inputs.carry_waypoints, obstacles: $inputs.obstacles,
             planner_clearance_m: $inputs.carry_clearance_m, force_threshold_n: $inputs.carry_force_threshold_n,
             online_legs: $inputs.carry_online_legs,
             holding: true}  # an object that slips out ends the carry (object_lost), not a place of nothing
    on: {success: put_down, collision: failure, object_lost: failure, default: failure}
  - id: put_down
    primitive: place
    on: {success: let_go, default: failure}
  - id: let_go
    primitive: release
    on: {success: success, default: failure}
