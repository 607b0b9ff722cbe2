# Direct deployment on a real SpiRob rig: dataflows/direct.yaml without the twin, configured for
# hardware (camera "0", socketcan can0, the rig's calibration; see dataflows/hardware/swim.yaml).
#   swim-flow run dataflows/hardware/direct.yaml --set policy.instruction="grasp the green hexagonal prism"
name: direct_hardware
description: Direct online deployment on the real rig - live frames and tendon lengths, execute 8 of 15, re-query.
nodes:
  - id: camera
    node: camera
    params: {source: "0", stall_timeout_s: 0.5}
  - id: policy
    node: policy
    params:
      checkpoint: checkpoints/swim_vla
      calibration: configs/calibration/rig.yaml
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
    params:
      interface: socketcan
      channel: can0
      bitrate: 1000000
      node_ids: [0, 1]
      spool_radius: 0.008
      home_lengths: [0.40248445, 0.40248445]
      play: 8
      on_empty: hold
      finish_when_done: true
      settle_s: 1.0
    inputs: {tick: timer/hz/10, commands: policy/chunk}
    finishes_run: true
stop:
  ready_timeout_s: 60
recording:
  jpeg_quality: 80             # camera frames as JPEG in the recording (~20x smaller than raw)
  blueprint: swim_deploy.blueprints:direct_blueprint # the direct layout (camera, policy view + anchors, latency, referee)
