# Direct deployment (the paper's "Direct SWIM-VLA"): the same checkpoint queried online.
#
#   live camera frame (rectified to the policy's 256x256 view through the calibration) + encoder
#   tendon lengths -> policy -> 15 commands, of which the motors play the first 8 at 10 Hz; when
#   they have been played the policy is queried again on the newest frame. The robot does not
#   wait: while the policy thinks, the motors hold the last torque, as they would on hardware.
#
# One trial (13 queries, ~10 s), then the run stops by itself and prints the referee's verdict:
#   swim-flow run dataflows/direct.yaml
#   swim-flow run dataflows/direct.yaml --set policy.extra_latency_ms=700    # a 7B model's latency
# dataflows/hardware/direct.yaml is the same deployment for a real rig.
name: direct
description: Direct online deployment - live frames and tendon lengths, execute 8 of 15, re-query.
nodes:
  - id: twin                      # the robot: remove on a real rig (see dataflows/hardware/direct.yaml)
    node: twin
    nice: -10                     # the twin is the physical world: a busy host must not slow it down
    params: {task: grasping, split: test, index: 0, camera_port: 18554, experimenter_port: 18555, fps: 20}
    inputs: {tick: timer/hz/10}
  - id: camera
    node: camera
    params: {source: "http://127.0.0.1:18554/stream.mjpg", stall_timeout_s: 0.5}
  - id: policy
    node: policy
    params:
      checkpoint: checkpoints/swim_vla
      calibration: configs/calibration/twin.yaml
      instruction: grasp green hexagonal prism
      max_queries: 13
      extra_latency_ms: 0
      threads: 1
    inputs:
      image: {source: camera/frame, queue_size: 1}
      tendons: {source: motors/tendons, queue_size: 1}
      executed: {source: motors/executed, queue_size: 1}   # read by previous_command checkpoints
      trigger: motors/played
  - id: motors
    node: can_motor
    nice: -5                      # the 10 Hz control loop keeps its ticks (and the 0.3 s watchdog fed) under load
    params: {home_lengths: [0.40248445, 0.40248445], play: 8, on_empty: hold, finish_when_done: true, settle_s: 1.0}
    inputs: {tick: timer/hz/10, commands: policy/chunk}
    finishes_run: true
stop:
  ready_timeout_s: 60
recording:
  jpeg_quality: 80             # camera frames as JPEG in the recording (~20x smaller than raw)
  blueprint: swim_deploy.blueprints:direct_blueprint # the direct layout (camera, policy view + anchors, latency, referee)
