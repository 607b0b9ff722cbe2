# A self-contained example: frames go source -> ping (invert) -> pong (echo) -> sink.
# The sink finishes the run after 40 frames. Try:  swim-flow run dataflows/examples/pingpong.yaml
name: pingpong
description: Synthetic frames bounced through two echo nodes into a counting sink.
nodes:
  - id: source
    node: frame_source
    params: {width: 64, height: 48, sim_dt: 0.05}
    inputs:
      tick: timer/hz/20
  - id: ping
    node: echo
    params: {mode: invert}
    inputs:
      in: source/frame
  - id: pong
    node: echo
    inputs:
      in: {source: ping/out, queue_size: 4, drop: oldest}
  - id: sink
    node: count_sink
    params: {count: 40}
    inputs:
      in: pong/out
    finishes_run: true
