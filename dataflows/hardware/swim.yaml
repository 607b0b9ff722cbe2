# SWIM on a real SpiRob rig: dataflows/swim.yaml without the twin, configured for hardware.
# What differs is configuration only (tests/deploy/test_dataflows.py checks it):
#   camera     source "0" (the overhead USB camera; or an IP camera's stream URL)
#   motors     socketcan on can0 (bring it up first: ip link set can0 up type can bitrate 1000000),
#              ODrive node ids 0 (left tendon) and 1 (right), the rig's spool radius and the
#              tendon lengths measured at the reset pose
#   segmenter  the rig's calibration, made once with
#              swim-flow calibrate --camera 0 --out configs/calibration/rig.yaml --table-pose X,Y,YAW --table-pose ...
# Reset the robot to its predefined configuration and lay out the objects, then:
#   swim-flow run dataflows/hardware/swim.yaml --set segmenter.instruction="grasp the green hexagonal prism"
name: swim_hardware
description: SWIM on the real rig - segment the first frame, roll the policy out virtually, play U open-loop.
nodes:
  - id: camera
    node: camera
    params: {source: "0", stall_timeout_s: 0.5}
  - id: segmenter
    node: segmenter
    params:
      calibration: configs/calibration/rig.yaml
      task: grasping
      instruction: grasp green hexagonal prism
    inputs: {frame: {source: camera/frame, queue_size: 1}}
  - id: virtual_world
    node: virtual_world
    params: {execute: 8, max_steps: 100}
    inputs: {scene: segmenter/scene, reply: policy/reply, policy_ready: policy/ready}
  - id: policy
    node: policy
    params: {checkpoint: checkpoints/swim_vla, extra_latency_ms: 0, threads: 1}
    inputs: {request: virtual_world/request}
  - id: motors
    node: can_motor
    nice: -5                      # the 10 Hz control loop keeps its ticks (and the 0.3 s watchdog fed) under load
    params:
      interface: socketcan
      channel: can0
      bitrate: 1000000
      node_ids: [0, 1]
      spool_radius: 0.008
      home_lengths: [0.40248445, 0.40248445]
      finish_when_done: true
      settle_s: 1.0
    inputs: {tick: timer/hz/10, commands: virtual_world/sequence}
    finishes_run: true
stop:
  ready_timeout_s: 60
recording:
  jpeg_quality: 80             # camera frames as JPEG in the recording (~20x smaller than raw)
  blueprint: swim_deploy.blueprints:swim_blueprint   # the SWIM layout (segmentation, virtual world + anchors, U, referee)
