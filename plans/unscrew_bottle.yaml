# yaml-language-server: $schema=task.schema.json
task: unscrew_bottle
description: >-
  Open a bottle with two arms (Fig. 3.18): one hand grasps the bottle from the side and shows it to the
  camera at a vantage pose, perception finds its cap, the other hand unscrews the cap and puts it on the table.
roles:
  holder: {doc: "grasps and holds the bottle (torso/left, the SDH2)"}
  turner: {doc: "unscrews the cap (torso/right, the Barrett)"}
inputs:
  bottle_approach: {type: pose, doc: "holder hand pose beside the bottle, backed off from it along the grasp direction (hand z, through the bottle's axis): the grasp moves in from there"}
  bottle_waypoints: {type: list, default: [], doc: "holder hand poses on the way to the bottle"}
  vantage: {type: pose, doc: "holder hand pose where the bottle is held up, seen by the camera"}
  turner_ready: {type: pose, doc: "turner hand pose above where the cap is expected, the fingers clear of the holder's hand, at the yaw of the cap grasp"}
  cap_near: {type: position, doc: "where the cap is expected at the vantage (base frame, m)"}
  cap_yaw: {type: number, default: 2.094, doc: "yaw of the turner's hand x at the cap (rad)"}
  cap_lift: {type: list, doc: "turner hand poses the freed cap is lifted to straight up from the unscrew, before the planned carry to the table: one pose a few cm over the cap (e.g. turner_ready)"}
  cap_place_approach: {type: pose, doc: "turner hand pose above where the cap goes on the table"}
outcomes: [success, failure]
start: to_bottle
nodes:
  - id: to_bottle
    primitive: transport
    role: holder
    params: {target: $inputs.bottle_approach, waypoints: $inputs.bottle_waypoints}
    on: {success: hold, default: failure}
  - id: hold
    primitive: grasp
    role: holder
    # The SDH2 from the side: the pinch (F1 and F3 opposed, across the bottle: two equal forces; in the
    # cylindrical preshape the two fingers push the free-standing bottle over the single thumb, which
    # gives way). The pinch is set here, before the hand moves in: the grasp's approach (MAX_DISTANCE,
    # nothing to touch until the fingers are around the body) brings it from bottle_approach.
    params: {pregrasp_type: pinch, pregrasp_size: 1.0, max_distance_m: 0.12}
    on: {success: show, default: failure}
  - id: show
    primitive: transport
    role: holder
    params: {target: $inputs.vantage}
    on: {success: ready, default: failure}
  - id: ready
    primitive: transport
    role: turner
    # the turner's planner sees the holder at its home, not where it holds the bottle: from its own home
    # a planned path to the cap sweeps the fingers through the holder's hand; from above it comes down
    params: {target: $inputs.turner_ready}
    on: {success: find_cap, default: failure}
  - id: find_cap
    primitive: detect_cap
    role: turner
    # radius 4.5 cm: the holder's palm, beside and behind the bottle's top, is higher than the cap and
    # 7-12 cm from it; within the default 12 cm it would be taken for the bottle's top. 60 s for the answer:
    # without OpenGL the sim ray-casts the snapshot, seconds on a busy machine
    params: {near: $inputs.cap_near, yaw_rad: $inputs.cap_yaw, radius_m: 0.045, query_timeout_s: 60.0}
    on: {found: turn, default: failure}
  - id: turn
    primitive: unscrew
    role: turner
    # the unscrew comes down onto the cap itself (its approach vector), in the pinch it sets first: in the
    # hand's cylindrical preshape, F1 and F2 would come down through the holder's fingers beside the cap
    params: {approach: $nodes.find_cap.outputs.approach}
    on: {success: cap_away, default: failure}
  - id: cap_away
    primitive: transport
    role: turner
    # up to over the cap first, straight (the on-line controller), then plan: the
    # planner models no held cap, and a joint path that dips as it swings knocks the freed cap's skirt on
    # the bottle's neck (the unscrew experiment's bottle 2: 40-49 N, Dec. 24)
    params: {target: $inputs.cap_place_approach, waypoints: $inputs.cap_lift, online_legs: 1}
    on: {success: put_cap, default: failure}
  - id: put_cap
    primitive: place
    role: turner
    on: {success: let_go, default: failure}
  - id: let_go
    primitive: release
    role: turner
    on: {success: success, default: failure}
