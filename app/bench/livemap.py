"""`hazardnav bench livemap`: server time per Live map update and per Annotate "next image".

A real viser server runs in this process with one real websocket client (a thread that drains
every message, so serialisation and sending are paid for). Measured:

- Live map update with 5,000 path points (4,999 coloured segments), 500 hazards and 32 stixel
  obstacle points, through
  `LiveScene.update` (props of existing nodes change) against the baseline `LiveScene.rebuild`
  (every node removed and re-added, map texture included). Server CPU per update is the
  process CPU time (all threads: our code + viser's encoder and sender) divided by updates.
  Targets: >= 20 updates/s, <= 10 ms CPU per update.
- Annotate "next image" for 640x480 frames with 6 boxes: `AnnotatePage.go(+1)` (store read,
  JPEG encode, image + boxes sent), target <= 50 ms.

`ratio` = baseline ms / incremental ms for the live map update.
"""

from __future__ import annotations

import tempfile
import threading
import time
from pathlib import Path

import numpy as np


def _drain_client(port: int) -> tuple[threading.Thread, threading.Event, list[int]]:
    import viser
    from websockets.sync.client import connect

    stop = threading.Event()
    received = [0]
    ready = threading.Event()

    def run() -> None:
        with connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"],
                     max_size=None) as ws:
            # viser registers a client once it reports its camera, as a browser does.
            import msgspec

            ws.send(msgspec.msgpack.encode({
                "type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
                "position": [0.0, -5.0, 2.0], "fov": 1.0, "near": 0.01, "far": 1000.0,
                "image_height": 800, "image_width": 1280, "look_at": [0.0, 0.0, 0.0],
                "up_direction": [0.0, 0.0, 1.0]}))
            ready.set()
            while not stop.is_set():
                try:
                    msg = ws.recv(timeout=0.2)
                except TimeoutError:
                    continue
                except Exception:  # noqa: BLE001 - server closed
                    return
                received[0] += len(msg)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    ready.wait(10)
    return t, stop, received


def _grid():
    from maps.grid import OccupancyGrid

    data = np.zeros((400, 400), np.int8)
    data[::40, :] = 100
    data[:, ::50] = 100
    return OccupancyGrid(data=data, resolution=0.05, origin=(0.0, 0.0, 0.0))


def _views(n: int, n_path: int = 5000, n_haz: int = 500):
    from app.live.view import LiveView

    rng = np.random.default_rng(0)
    t = np.linspace(0, 6 * np.pi, n_path)
    base = np.stack([10 + 8 * np.cos(t) * t / 20, 10 + 8 * np.sin(t) * t / 20], 1)
    hz = rng.uniform(0, 20, (n_haz, 2))
    cols = rng.integers(0, 255, (n_haz, 3), dtype=np.uint8)
    out = []
    for k in range(n):
        p = base + 0.01 * k
        seg = np.zeros((n_path - 1, 2, 3), np.float32)
        seg[:, 0, :2], seg[:, 1, :2], seg[:, :, 2] = p[:-1], p[1:], 0.03
        zones = ((np.arange(n_path - 1) + k) // 400) % 3
        out.append(LiveView(pose=(float(p[0, 0]), float(p[0, 1]), 0.1 * k), trail=p[:200],
                            segments=seg, segment_zones=zones, hazard_xy=hz + 0.001 * k,
                            hazard_colours=cols,
                            hazard_labels=[f"person {d:.1f} m" for d in range(8)],
                            obstacle_xyz=np.column_stack([hz[:32] + 0.002 * k, np.zeros(32)])))
    return out


def _time_updates(server, fn, views) -> tuple[float, float]:
    """(wall ms, process CPU ms) per update, messages flushed each time."""
    c0, w0 = time.process_time(), time.perf_counter()
    for v in views:
        with server.atomic():
            fn(v)
        server.flush()
    time.sleep(0.05)  # let the sender thread finish the last batch (counted in CPU)
    n = len(views)
    return ((time.perf_counter() - w0 - 0.05) * 1e3 / n, (time.process_time() - c0) * 1e3 / n)


def _annotate_next(server, client, n_images: int) -> float:
    from app.ui import annotate
    from app.ui.state import AppState, ClientState, StoreHub
    from labeling.store import Store

    tmp = Path(tempfile.mkdtemp(prefix="bench-livemap-"))
    s = Store.open(tmp / "bench.db")
    rng = np.random.default_rng(1)
    names = s.classes.names()
    for i in range(n_images):
        img = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
        img = np.ascontiguousarray(np.repeat(np.repeat(img[::8, ::8], 8, 0), 8, 1))
        iid = s.images.add(img, split="train", source="synthetic", name=f"f{i}")
        for b in range(6):
            x, y = 20 + 90 * b, 40 + 50 * b
            s.boxes.add(iid, names[b % len(names)], x, y, x + 80, y + 120)
    s.close()
    app = AppState(stores=StoreHub(tmp / "bench.db"))
    cs = ClientState(client_id=client.client_id)
    page = annotate.build(client, app, cs)
    times = []
    for _ in range(n_images - 1):
        t0 = time.perf_counter()
        page.go(+1)
        times.append((time.perf_counter() - t0) * 1e3)
    app.stores.close()
    return float(np.median(times))


def run(full: bool = False) -> dict:
    import viser

    from app.ui.live_scene import LiveScene

    n_inc, n_base, n_img = (400, 40, 60) if full else (60, 8, 12)
    server = viser.ViserServer(host="127.0.0.1", port=8790, verbose=False)
    port = server.get_port()
    thread, stop, received = _drain_client(port)
    deadline = time.monotonic() + 10
    while not server.get_clients() and time.monotonic() < deadline:
        time.sleep(0.05)
    client = next(iter(server.get_clients().values()))
    try:
        live = LiveScene(server.scene)
        live.set_map(_grid())
        views = _views(max(n_inc, n_base) + 1)
        live.update(views[0])
        inc_wall, inc_cpu = _time_updates(server, live.update, views[1:n_inc + 1])
        base_wall, base_cpu = _time_updates(server, live.rebuild, views[1:n_base + 1])
        next_ms = _annotate_next(server, client, n_img)
    finally:
        stop.set()
        thread.join(timeout=2)
        server.stop()
    res = {
        "path_points": 5000, "hazards": 500,
        "update_wall_ms": round(inc_wall, 2), "update_cpu_ms": round(inc_cpu, 2),
        "updates_per_s": round(1000.0 / inc_wall, 1),
        "baseline": "rebuild every node (LiveScene.rebuild)",
        "baseline_wall_ms": round(base_wall, 2), "baseline_cpu_ms": round(base_cpu, 2),
        "ratio": round(base_wall / inc_wall, 2),
        "annotate_next_image_ms": round(next_ms, 2),
        "bytes_sent_to_client": int(received[0]),
        "meets_20_per_s": bool(1000.0 / inc_wall >= 20),
        "meets_10ms_cpu": bool(inc_cpu <= 10.0),
        "meets_50ms_next_image": bool(next_ms <= 50.0),
    }
    print(f"{'measure':34s} {'value':>10s}")
    for k, v in res.items():
        print(f"{k:34s} {v!s:>10s}")
    return res
