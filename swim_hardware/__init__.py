"""swim_hardware: host-side drivers that run unchanged against the real robot or the physical twin.

Camera capture (``cv2.VideoCapture`` over a USB index, a stream URL or a file), the ODrive
CANSimple motor protocol (a DBC decoded with cantools) and its two-axis torque driver, a python-can
interface plugin that carries CAN frames between processes over Zenoh on 127.0.0.1, and the
one-time planar camera calibration. Nothing here knows the twin: switching to hardware is
configuration (camera source, CAN interface/channel, node ids, spool radius, calibration file).
"""
