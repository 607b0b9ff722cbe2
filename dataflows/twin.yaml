# The physical twin on its own, as a lab's robot is: always on, reached only through its camera
# stream and its CAN bus. Start it once, then run deployments against it (dataflows/*.yaml with
# `--set` pointing at this twin, or the trial harness), calibrate against it, and drive it through
# the experimenter channel (docs/twin.md).
#
#   swim-flow run dataflows/twin.yaml
#     camera:        http://127.0.0.1:18554/stream.mjpg
#     experimenter:  http://127.0.0.1:18555   (reset, layout, board, verdict: harnesses only)
#     CAN:           interface swim_zenoh, channel twin, endpoint tcp/127.0.0.1:7450
name: twin
description: The physical twin rig (wall-clock MuJoCo SpiRob, MJPEG camera, ODrive CANSimple controllers).
nodes:
  - id: twin
    node: twin
    nice: -10                     # the twin is the physical world: a busy host must not slow it down
    params:
      can_endpoint: tcp/127.0.0.1:7450
      can_listen: true
      camera_port: 18554
      experimenter_port: 18555
      fps: 20                     # the C920 runs at 30 fps; 2 cores sustain 20 with 2x headroom (benchmarks/twin.py)
    inputs:
      tick: timer/hz/10
recording:
  enabled: false
