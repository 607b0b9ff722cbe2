# The physical twin of the SpiRob rig: how it differs from the nominal world the policy was trained in.
#
# Every entry gives the published RANGE of a real rig's deviation, its SOURCE, and the VALUE this twin
# has: one draw from the range (dynamics/placement seed 20261215, camera seed 20261216, made with
# `python -m swim_twin.config draw`), frozen on 2026-12-15 before the first deployment trial.
# Do not tune these values to make a deployment look better: swim_twin.config.FROZEN_SHA256 pins this
# file and tests/twin/test_twin_config.py fails on any change. A new twin is a new file and a new note.
version: 1
seed: 20261215
frozen: "2026-12-15"
encoder_counts_per_turn: 16384   # ODrive S1 / M8325s onboard absolute encoder: 14 bit

dynamics:
  joint_stiffness_scale:       # x nominal k_i, per joint (24): printed TPU hinge stiffness varies unit to unit
    range: [0.9, 1.1]
    distribution: uniform
    source: "robosuite DomainRandomizationWrapper default stiffness_perturbation_ratio 0.1 (robosuite/wrappers/domain_randomization_wrapper.py)"
    value: [0.968452, 0.920854, 1.035623, 0.915731, 0.977077, 0.992768, 0.957186, 1.058001, 1.04032, 1.053042, 1.066911, 0.997083, 0.904952, 0.909875, 1.084334, 1.028438, 1.05786, 1.038332, 1.07627, 0.955565, 1.026352, 0.902497, 1.062331, 0.939113]
  joint_damping_scale:         # x nominal c_i, per joint (24)
    range: [0.5, 2.0]
    distribution: loguniform
    source: "OpenAI et al. 2018, Learning Dexterous In-Hand Manipulation, arXiv:1808.00177, Table 1 (joint damping x loguniform(0.3, 3.0)); Peng et al. 2018, arXiv:1710.06537, Table I; a single rig takes the inner half-decade"
    value: [1.237864, 0.640049, 1.419636, 0.784743, 0.76315, 0.675888, 1.696893, 1.549392, 0.872044, 1.941932, 0.982098, 0.895758, 0.606739, 0.710127, 0.95701, 1.670682, 0.501416, 0.822553, 1.226985, 0.566283, 0.637034, 1.408062, 1.581076, 1.243923]
  tendon_friction_scale:       # x nominal tendon frictionloss (left, right): tendon-sheath friction
    range: [1.0, 2.0]
    distribution: uniform
    source: "tendon-sheath hysteresis in tendon-driven continuum robots, arXiv:2503.02720 (friction at or above the nominal model's, up to twice)"
    value: [1.298211, 1.120354]
  tendon_slack_m:              # play between spool and tendon, re-taken on reversal (left, right)
    range: [0.0005, 0.0015]
    distribution: uniform
    source: "tendon slack / backlash of 0.5-1.5 mm in tendon-driven continuum robots, arXiv:2503.02720"
    value: [0.001104, 0.000942]
  torque_constant_scale:       # delivered / commanded motor torque (left, right)
    range: [0.9, 1.1]
    distribution: uniform
    source: "motor torque constant tolerance +-10 % (BLDC datasheet Kt tolerance; ODrive torque_constant = 8.27 / KV is itself an approximation)"
    value: [1.063534, 1.089722]
  actuator_lag_s:              # first-order current-loop / drive lag (left, right)
    range: [0.010, 0.030]
    distribution: uniform
    source: "actuator lag tau 10-30 ms as modelled with MuJoCo dyntype=filter in sim-to-real work (swim design note, shared/design.md 'Twin magnitudes')"
    value: [0.02632, 0.01951]
  command_delay_s:             # host send -> torque applied (CAN + firmware)
    range: [0.013, 0.013]
    distribution: fixed
    source: "measured command delay of about 13 ms on USB-CAN + ODrive set-ups (swim design note, shared/design.md 'Twin magnitudes')"
    value: 0.013
  command_jitter_s:            # +- uniform jitter on that delay
    range: [0.003, 0.003]
    distribution: fixed
    source: "a few ms of jitter on the command delay (swim design note, shared/design.md 'Twin magnitudes')"
    value: 0.003
  contact_friction_scale:      # x nominal robot-object friction
    range: [0.7, 1.3]
    distribution: uniform
    source: "OpenAI et al. 2018, arXiv:1808.00177, Table 1: surface friction coefficients x uniform(0.7, 1.3)"
    value: 0.795325

placement:                     # a person lays out each trial's objects by hand
  position_error_m:            # per object, per axis, uniform in +-this
    range: [0.005, 0.005]
    distribution: fixed
    source: "hand placement of objects to +-5 mm (swim design note, shared/design.md 'Twin magnitudes')"
    value: 0.005
  yaw_error_deg:               # per object, uniform in +-this
    range: [3.0, 3.0]
    distribution: fixed
    source: "hand placement of objects to +-3 deg (swim design note, shared/design.md 'Twin magnitudes')"
    value: 3.0

camera:                        # a Logitech C920-class USB camera above the table
  width: {value: 640, range: [640, 640], distribution: fixed, source: "C920 at 640x480"}
  height: {value: 480, range: [480, 480], distribution: fixed, source: "C920 at 640x480"}
  focal_px: {value: 642.0, range: [642.0, 642.0], distribution: fixed, source: "public Logitech C920 calibrations at 640x480: f about 642 px"}
  principal_point: {value: [322.6, 236.8], range: [230.0, 330.0], distribution: fixed, source: "public Logitech C920 calibrations: principal point a few px off the image centre"}
  distortion: {value: [0.06, -0.2, 0.0004, -0.0003, 0.0], range: [-0.2, 0.06], distribution: fixed, source: "public Logitech C920 calibrations: k1 about 0.06, k2 about -0.2, tangential terms below 1e-3"}
  mount_m: {value: [0.175, 0.0, 1.0], range: [0.0, 1.0], distribution: fixed, source: "the nominal overhead mount: above the centre of the camera window (0.175, 0), 1.0 m over the table"}
  position_offset_m: {value: [0.000747, -0.009058, 0.009741], range: [-0.01, 0.01], distribution: uniform, source: "camera pose error +-1 cm (Tobin et al. 2017, Domain Randomization, arXiv:1703.06907)"}
  tilt_deg: {value: [0.270177, -1.169157, 0.572982], range: [-2.0, 2.0], distribution: uniform, source: "camera mounting tilt/roll of 1-2 deg (Tobin et al. 2017, arXiv:1703.06907)"}
  exposure_gain: {value: 0.985713, range: [0.9, 1.1], distribution: uniform, source: "light level +-10 % (Tobin et al. 2017, arXiv:1703.06907)"}
  white_balance_gain: {value: [1.04864, 0.962054, 0.979134], range: [0.95, 1.05], distribution: uniform, source: "white balance +-5 % per channel (swim design note, shared/design.md 'Twin magnitudes')"}
  noise_sigma: {value: 2.0, range: [2.0, 2.0], distribution: fixed, source: "sensor noise sigma about 2/255 for a webcam in room light"}
  jpeg_quality: {value: 80, range: [80, 80], distribution: fixed, source: "MJPEG stream quality about 80 (C920 MJPEG mode)"}
  latency_frames: {value: 1, range: [1, 2], distribution: uniform, source: "1-2 frames of capture latency at 30 fps (webcam pipelines)"}
  fps: {value: 30, range: [30, 30], distribution: fixed, source: "C920 at 30 fps"}

look:                          # the lab's light (RenderStyle overrides of the nominal room)
  light_scale: {value: 1.08085, range: [0.9, 1.1], distribution: uniform, source: "light level +-10 % (Tobin et al. 2017, arXiv:1703.06907)"}
  light_dir: {value: [0.1, -0.2, -1.0], range: [-1.0, 1.0], distribution: fixed, source: "ceiling light, not the nominal render's direction"}
