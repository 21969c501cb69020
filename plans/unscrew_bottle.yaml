# yaml-language-server: $schema=task.schema.json
task: unscrew_bottle
description: >-
  Open a bottle with two arms (Fig. 3.18): one hand grasps the bottle from the side and shows it to the
  camera at a vantage pose, perception finds its cap, the other hand unscrews the cap and puts it on the table.
roles:
  holder: {doc: "grasps and holds the bottle (torso/left, the SDH2)"}
  turner: {doc: "unscrews the cap (torso/right, the Barrett)"}
inputs:
  bottle_approach: {type: pose, doc: "holder hand pose beside the bottle, fingers open around it"}
  bottle_waypoints: {type: list, default: [], doc: "holder hand poses on the way to the bottle"}
  vantage: {type: pose, doc: "holder hand pose where the bottle is held up, seen by the camera"}
  cap_near: {type: position, doc: "where the cap is expected at the vantage (base frame, m)"}
  cap_yaw: {type: number, default: 2.094, doc: "yaw of the turner's hand x at the cap (rad)"}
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
    params: {pregrasp_size: 1.0}
    on: {success: show, default: failure}
  - id: show
    primitive: transport
    role: holder
    params: {target: $inputs.vantage}
    on: {success: find_cap, default: failure}
  - id: find_cap
    primitive: detect_cap
    role: turner
    params: {near: $inputs.cap_near, yaw_rad: $inputs.cap_yaw}
    on: {found: to_cap, default: failure}
  - id: to_cap
    primitive: transport
    role: turner
    params: {target: $nodes.find_cap.outputs.approach, waypoints: $nodes.find_cap.outputs.approach_waypoints}
    on: {success: turn, default: failure}
  - id: turn
    primitive: unscrew
    role: turner
    on: {success: cap_away, default: failure}
  - id: cap_away
    primitive: transport
    role: turner
    params: {target: $inputs.cap_place_approach}
    on: {success: put_cap, default: failure}
  - id: put_cap
    primitive: place
    role: turner
    on: {success: let_go, default: failure}
  - id: let_go
    primitive: release
    role: turner
    on: {success: success, default: failure}
