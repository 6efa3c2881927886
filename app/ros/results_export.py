"""A run's results out as a ROS 2 MCAP bag that opens in Foxglove or RViz.

Per image of the run, at the image's capture time (or its index in seconds when it has
none): `/hazardnav/hazards` visualization_msgs/MarkerArray (a sphere per detection with a 3D
position, a text label with class and distance) and `/hazardnav/zone` std_msgs/String (JSON:
image id, worst zone, detection count). Positions are in the camera optical frame, as the
distance job stores them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from app.ros.bagfile import BagError

ZONE_RANK = {"red": 2, "yellow": 1, "green": 0}
ZONE_RGBA = {"red": (1.0, 0.1, 0.1, 0.9), "yellow": (1.0, 0.85, 0.0, 0.9),
             "green": (0.1, 0.8, 0.2, 0.9), None: (0.6, 0.6, 0.6, 0.9)}
FRAME_ID = "camera_color_optical_frame"


def export_results(store, run_id: int, out: str | Path) -> dict:
    """Write run `run_id`'s detections as a new MCAP bag folder `out`; returns counts."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    out = Path(out)
    if out.exists():
        raise BagError(f"{out}: already exists; choose a new folder for the results bag")
    run = store.runs.get(run_id)
    dets = store.detections.of_run(run_id)
    by_image: dict[int, list[dict]] = {}
    for d in dets:
        by_image.setdefault(d["image_id"], []).append(d)
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    n_markers = 0
    with Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c_mark = w.add_connection("/hazardnav/hazards", "visualization_msgs/msg/MarkerArray",
                                  typestore=ts)
        c_zone = w.add_connection("/hazardnav/zone", "std_msgs/msg/String", typestore=ts)
        for k, image_id in enumerate(sorted(by_image)):
            img = store.images.get(image_id)
            t = float(img.get("capture_time") or k)
            stamp = T["builtin_interfaces/msg/Time"](sec=int(t), nanosec=int((t % 1) * 1e9))
            header = T["std_msgs/msg/Header"](stamp=stamp, frame_id=FRAME_ID)
            markers = []
            worst = None
            for j, d in enumerate(by_image[image_id]):
                zone = d.get("zone")
                if zone and (worst is None or ZONE_RANK[zone] > ZONE_RANK[worst]):
                    worst = zone
                if d.get("z") is None:
                    continue
                label = d.get("class_name") or "?"
                text = f"{label} {d['distance_m']:.2f} m" if d.get("distance_m") else label
                for mtype, ns, scale, txt in ((2, "hazards", 0.2, ""), (9, "labels", 0.15, text)):
                    r, g, b, a = ZONE_RGBA.get(zone, ZONE_RGBA[None])
                    markers.append(_marker(T, header, ns, j, mtype, (d["x"], d["y"], d["z"]),
                                           scale, (r, g, b, a), txt))
            n_markers += len(markers)
            bag_t = int(round(t * 1e9))
            w.write(c_mark, bag_t, ts.serialize_cdr(
                T["visualization_msgs/msg/MarkerArray"](markers=markers), c_mark.msgtype))
            zone_json = json.dumps({"image_id": image_id, "zone": worst,
                                    "detections": len(by_image[image_id]), "run_id": run["id"]})
            w.write(c_zone, bag_t, ts.serialize_cdr(T["std_msgs/msg/String"](data=zone_json),
                                                     c_zone.msgtype))
    return {"images": len(by_image), "detections": len(dets), "markers": n_markers, "path": str(out)}


def _marker(T, header, ns: str, mid: int, mtype: int, xyz, scale: float, rgba, text: str):
    point = T["geometry_msgs/msg/Point"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))
    quat = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    return T["visualization_msgs/msg/Marker"](
        header=header, ns=ns, id=mid, type=mtype, action=0,
        pose=T["geometry_msgs/msg/Pose"](position=point, orientation=quat),
        scale=T["geometry_msgs/msg/Vector3"](x=scale, y=scale, z=scale),
        color=T["std_msgs/msg/ColorRGBA"](r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
        lifetime=T["builtin_interfaces/msg/Duration"](sec=1, nanosec=0), frame_locked=False,
        points=[], colors=[], texture_resource="",
        texture=T["sensor_msgs/msg/CompressedImage"](
            header=header, format="", data=np.zeros(0, np.uint8)),
        uv_coordinates=[], text=text, mesh_resource="",
        mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False,
    )
