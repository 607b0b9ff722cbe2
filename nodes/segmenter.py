"""Segmenter node: SWIM's scene initialisation from the first camera frame.

The first ``frame`` is segmented in HSV per colour (swim_deploy.segmentation), the objects'
image centroids are mapped to the table through the one-time planar calibration at their known
top height (swim_deploy.scene_estimate), the instruction picks the target by colour and shape,
and the resulting scene spec goes to the virtual world. No target, two candidates, or an object
outside the workspace is a clear error before any motion: the node fails and the run stops.
Later frames are ignored (SWIM plans once, then executes open-loop).
"""

from __future__ import annotations

from dataclasses import dataclass

from swim_flow import NodeSpec, Port, param
from swim_flow.messages import Image, Points2D, Record


@dataclass
class Params:
    calibration: str = param("configs/calibration/rig.yaml", "camera calibration YAML (swim-flow calibrate)")
    task: str = param("grasping", "task of this trial", choices=("packing", "reaching", "grasping"))
    instruction: str = param("grasp the green hexagonal prism", "the instruction (names the target)")
    reset_joints: list[float] = param(default_factory=list,
                                      help="the robot's predefined reset configuration (24 angles, rad; empty = straight)")


SPEC = NodeSpec(
    description="Segments the first frame (HSV), maps objects to the table (calibration), emits the virtual scene.",
    params=Params,
    inputs={"frame": Port("camera frames (only the first is used)", (Image,))},
    outputs={
        "scene": Port("the estimated scene (SceneSpec record) for the virtual world", (Record,)),
        "objects": Port("detections: labels, centroids, sizes, yaws, contours (pixels)", (Record,)),
        "centroids": Port("image centroids of the detections, labelled", (Points2D,)),
        "mask": Port("the frame with the detected outlines drawn", (Image,)),
    },
)


def run(node, params: Params) -> None:
    import time

    import cv2
    import numpy as np

    from spirob.scene import RobotSpec
    from swim_deploy.scene_estimate import estimate_scene
    from swim_deploy.segmentation import segment
    from swim_hardware.calibration import Calibration

    calibration = Calibration.load(params.calibration)  # errors name the file and the key
    robot = RobotSpec(reset_joints=tuple(params.reset_joints))
    for event in node:
        if not (event.type == "INPUT" and event.id == "frame"):
            continue
        t0 = time.perf_counter()
        frame = np.asarray(event.value.data)
        dets = segment(frame)
        labels = [f"{d.colour.value} {d.shape.value}" for d in dets]
        node.send_output("centroids", Points2D(np.array([d.centroid_px for d in dets]).reshape(-1, 2),
                                               frame="pixels", labels=labels))
        node.send_output("objects", Record({"detections": [
            {"label": lab, "centroid_px": list(d.centroid_px), "size_px": d.size_px, "yaw": d.yaw,
             "score": d.score, "confidence": d.confidence, "contour": np.asarray(d.contour, np.float32)}
            for lab, d in zip(labels, dets)]}, schema="detections"))
        overlay = np.ascontiguousarray(frame.copy())
        for d in dets:
            cv2.polylines(overlay, [np.round(np.asarray(d.contour)).astype(np.int32)], True, (255, 0, 255), 1)
        node.send_output("mask", Image(overlay))
        spec = estimate_scene(dets, calibration, params.instruction, params.task, robot=robot)  # TargetError etc.
        node.send_output("scene", Record(spec.to_dict(), schema="scene_spec"))
        node.logger.info("scene from frame %d in %.0f ms: %s; target: %s", event.header.seq,
                         1000 * (time.perf_counter() - t0), ", ".join(labels) or "no objects",
                         spec.target.name if spec.target else "none")
        break
    for _ in node:  # keep the scene topic open until the run ends (the virtual world reads it once)
        pass
