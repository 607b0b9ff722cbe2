# SWIM deployment (the paper's "SWIM"): plan in the virtual world, then play open-loop.
#
#   first camera frame -> segmenter (HSV, shapes, calibration -> table) -> virtual_world
#   (the nominal MuJoCo world rebuilt with the predefined object models; iterative rollout with
#   the policy node: execute 8 of 15, append to U, stop at virtual completion) -> the whole
#   sequence U -> motors play it open-loop at 10 Hz, with no policy query during execution.
#
# One trial, then the run stops by itself and prints the referee's verdict. Try:
#   swim-flow run dataflows/swim.yaml
#   swim-flow run dataflows/swim.yaml --set twin.index=23 --set segmenter.instruction="wrap around the green hexagonal prism"
# Here the robot is the physical twin (the `twin` node: its camera stream and its CAN bus);
# dataflows/hardware/swim.yaml is the same deployment for a real rig.
name: swim
description: SWIM - segment the first frame, roll the policy out virtually, play the sequence open-loop.
nodes:
  - id: twin                      # the robot: remove on a real rig (see dataflows/hardware/swim.yaml)
    node: twin
    nice: -10                     # the twin is the physical world: a busy host must not slow it down
    params: {task: grasping, split: test, index: 0, camera_port: 18554, experimenter_port: 18555, fps: 20}
    inputs: {tick: timer/hz/10}
  - id: camera
    node: camera
    params: {source: "http://127.0.0.1:18554/stream.mjpg", stall_timeout_s: 0.5}
  - id: segmenter
    node: segmenter
    params:
      calibration: configs/calibration/twin.yaml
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
    params: {home_lengths: [0.40248445, 0.40248445], finish_when_done: true, settle_s: 1.0}
    inputs: {tick: timer/hz/10, commands: virtual_world/sequence}
    finishes_run: true
stop:
  ready_timeout_s: 60
recording:
  jpeg_quality: 80             # camera frames as JPEG in the recording (~20x smaller than raw)
  blueprint: swim_deploy.blueprints:swim_blueprint   # the SWIM layout (segmentation, virtual world + anchors, U, referee)
