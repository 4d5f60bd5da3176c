"""Rerun recording of a survey-replay run (DESIGN.md §9), streamed as the run goes.

Layout (world coordinates: local ENU metres, x east, y north):

- timelines `node` (sequence: image / node index) and `time` (log time, absolute);
- `camera/image`: each node's image, downscaled and JPEG-encoded (rr.EncodedImage),
  logged as the log is read, and `camera/image/keypoints` its ORB keypoints;
  `world/flown/vehicle` the current node position;
- `world/flown/path`, `world/flown/nodes` (coloured by feature density; featureless
  nodes drawn red), `world/flown/links/measured`, `world/flown/links/predicted`,
  `world/flown/ellipses` (1-sigma CRLB ellipses as LineStrips2D, scaled by a stated
  factor for visibility);
- the same under `world/replanned/...` (removed nodes as grey crosses under
  `world/replanned/removed`), `world/featureless` (region boxes);
- `plots/std/{flown,flown_predicted,replanned}` and `plots/feature_density` (Scalars
  on the `node` timeline; the flown series also on `time`);
- `report`: markdown summary (TextDocument).

A blueprint lays out the flown and re-planned maps, the image, the plots and the report. The .rrd is written under a
temporary name and renamed when the recording is complete (atomic).
"""
from __future__ import annotations

import contextlib
import math
from pathlib import Path
from typing import Any

import numpy as np

from .outputs import atomic_path

APP_ID = "survey-replay"
IMAGE_MAX_WIDTH = 320        # px: recorded image width (keeps a 1,000-image .rrd small)
JPEG_QUALITY = 80


def visibility_scale(std_m: np.ndarray, spacing_m: float) -> float:
    """A 'nice' factor (1, 2, 5 x 10^k) making the median 1-sigma ellipse about a
    third of the node spacing, so ellipses are visible but do not overlap much."""
    std = np.asarray(std_m, dtype=float)
    std = std[np.isfinite(std) & (std > 0)]
    if not len(std) or not spacing_m > 0:
        return 1.0
    raw = 0.35 * spacing_m / float(np.median(std))
    if raw <= 1.0:
        return 1.0
    e = math.floor(math.log10(raw))
    for m in (5, 2, 1):
        if m * 10 ** e <= raw:
            return float(m * 10 ** e)
    return float(10 ** e)


def ellipse_strips(centres: np.ndarray, cov: np.ndarray, scale: float,
                   samples: int = 25) -> np.ndarray:
    """(n, samples, 2) closed 1-sigma ellipse outlines of 2x2 covariances (m^2), scaled."""
    S = np.asarray(cov, dtype=float)[:, :2, :2]
    S = 0.5 * (S + np.swapaxes(S, 1, 2))
    w, V = np.linalg.eigh(S)
    w = np.sqrt(np.maximum(w, 0.0)) * scale
    t = np.linspace(0.0, 2 * np.pi, samples)
    circle = np.stack([np.cos(t), np.sin(t)], axis=0)           # (2, s)
    pts = np.einsum("nij,nj,js->nsi", V, w, circle)
    return np.asarray(centres, dtype=float)[:, None, :2] + pts


def density_colors(density: np.ndarray, featureless: np.ndarray | None = None) -> np.ndarray:
    """(n, 4) uint8 RGBA: viridis by feature density (robust range), red if featureless."""
    from matplotlib import colormaps

    d = np.asarray(density, dtype=float)
    ok = np.isfinite(d)
    lo, hi = (np.percentile(d[ok], [2, 98]) if ok.any() else (0.0, 1.0))
    x = np.clip((d - lo) / max(hi - lo, 1e-12), 0, 1)
    x[~ok] = 0.0
    rgba = (colormaps["viridis"](x) * 255).astype(np.uint8)
    if featureless is not None:
        rgba[np.asarray(featureless, bool)] = (230, 40, 40, 255)
    return rgba


def encode_image(gray: np.ndarray, max_width: int = IMAGE_MAX_WIDTH,
                 quality: int = JPEG_QUALITY) -> bytes | None:
    """Downscale a uint8 image to at most `max_width` px wide and JPEG-encode it."""
    import cv2

    if gray is None or gray.size == 0:
        return None
    h, w = gray.shape[:2]
    if w > max_width:
        gray = cv2.resize(gray, (max_width, max(1, round(h * max_width / w))),
                          interpolation=cv2.INTER_AREA)
    ok, buf = cv2.imencode(".jpg", gray, [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else None


def _check_viewer(url: str) -> None:
    """Fail early (exit 5) when nothing listens at a --connect URL (else Rerun retries
    in the background and the run ends with a flush error)."""
    import socket
    from urllib.parse import urlparse

    from .errors import OutputError, UsageError

    u = urlparse(url.replace("rerun+", "", 1))
    if u.scheme not in ("http", "https") or not u.hostname:
        raise UsageError(f"--connect {url!r}: expected a Rerun URL like "
                         "rerun+http://127.0.0.1:9876/proxy")
    port = u.port or (443 if u.scheme == "https" else 9876)
    try:
        socket.create_connection((u.hostname, port), timeout=3.0).close()
    except OSError as exc:
        raise OutputError(f"no Rerun viewer at {url} ({exc.strerror or exc}); start one with "
                          "`rerun` or use --spawn / drop --connect") from None


def blueprint():
    """Flown and re-planned maps stacked on the left (same featureless regions on both);
    camera image, per-node std, feature density and the report on the right."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="world", name="flown (ENU, m)",
                                  contents=["+ /world/flown/**", "+ /world/featureless"]),
                rrb.Spatial2DView(origin="world", name="re-planned (ENU, m)",
                                  contents=["+ /world/replanned/**", "+ /world/featureless"]),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera", name="camera image"),
                rrb.TimeSeriesView(origin="plots/std", name="CRLB std per node (m)"),
                rrb.TimeSeriesView(origin="plots/feature_density", name="feature density"),
                rrb.TextDocumentView(origin="report", name="report"),
                row_shares=[3, 2, 1, 2],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class Recorder:
    """Streams a run into Rerun: an .rrd file and/or a live viewer.

    `rrd_path` None and neither `spawn` nor `connect` gives a disabled recorder
    whose methods do nothing (so the pipeline needs no ifs).
    """

    def __init__(self, *, rrd_path: str | Path | None = None, spawn: bool = False,
                 connect: str | None = None, app_id: str = APP_ID,
                 recording_name: str | None = None) -> None:
        self.enabled = bool(rrd_path or spawn or connect)
        self.rrd_path = Path(rrd_path) if rrd_path else None
        self._stack = contextlib.ExitStack()
        self.rec: Any = None
        self.images_logged = 0
        self.warnings: list[str] = []
        if not self.enabled:
            return
        if connect:        # before any file is created
            _check_viewer(connect)
        import rerun as rr

        self.rr = rr
        self.rec = rr.RecordingStream(app_id)
        # Only the two timelines of DESIGN.md §9 (no wall-clock `log_time` / `log_tick`).
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        sinks = []
        if self.rrd_path is not None:
            self._tmp = self._stack.enter_context(atomic_path(self.rrd_path))
            sinks.append(rr.FileSink(str(self._tmp)))
        if spawn:
            port = 9876
            url = f"rerun+http://127.0.0.1:{port}/proxy"
            try:
                import shutil
                import sys

                # The viewer installed with rerun-sdk sits beside the interpreter, which may
                # not be on PATH (e.g. running .venv/bin/survey-replay directly).
                exe = Path(sys.executable).parent / "rerun"
                rr.spawn(port=port, connect=False, hide_welcome_screen=True, recording=self.rec,
                         executable_path=str(exe) if exe.exists() and not shutil.which("rerun")
                         else None)
                _check_viewer(url)
                sinks.append(rr.GrpcSink(url))
            except Exception as exc:   # no display, no viewer binary: keep the file, say so
                from .errors import OutputError

                first = (f"it is not listening on port {port}; no display?" if isinstance(exc, OutputError)
                         else str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__)
                self.warnings.append(f"--spawn: no Rerun viewer could be started ({first}); "
                                     "open the saved recording with `rerun FILE` instead")
        if connect:
            sinks.append(rr.GrpcSink(connect))
        self.rec.set_sinks(*sinks, default_blueprint=blueprint())
        if recording_name:
            self.rec.send_recording_name(recording_name)

    # ------------------------------------------------------------------ time
    def _at(self, node: int | None, t_ns: int | None) -> None:
        self.rec.reset_time()
        if node is not None:
            self.rec.set_time("node", sequence=int(node))
        if t_ns is not None:
            self.rec.set_time("time", timestamp=np.datetime64(int(t_ns), "ns"))

    # ------------------------------------------------------------------ streaming
    def image(self, index: int, t_ns: int, gray: np.ndarray | None) -> None:
        """Log one node's image (downscaled JPEG) on both timelines."""
        if not self.enabled or gray is None:
            return
        data = encode_image(gray)
        if data is None:
            return
        self._at(index, t_ns)
        self.rec.log("camera/image", self.rr.EncodedImage(contents=data, media_type="image/jpeg"))
        self.images_logged += 1

    def keypoints(self, indices: np.ndarray, t_ns: np.ndarray, features: list) -> None:
        """`camera/image/keypoints`: each image's ORB keypoints drawn over the recorded
        (downscaled) image, on the same timelines, in one columnar send.

        `features[k]` belongs to image `indices[k]`; keypoints are in the vision stage's
        working pixels and are scaled to the recorded image width.
        """
        if not self.enabled or not len(features):
            return
        rr = self.rr
        pts, lengths = [], []
        for f in features:
            ow = f.original_size[0]
            if not getattr(f, "ok", False) or not ow or not f.size[0] or not len(f.keypoints):
                lengths.append(0)
                continue
            scale = min(ow, IMAGE_MAX_WIDTH) / f.size[0]
            pts.append(np.asarray(f.keypoints, dtype=np.float32) * np.float32(scale))
            lengths.append(len(f.keypoints))
        if not pts:
            return
        self.rec.log("camera/image/keypoints", rr.Points2D.from_fields(radii=1.0,
                                                                        colors=[(60, 255, 120)]),
                     static=True)
        self.rec.send_columns(
            "camera/image/keypoints",
            indexes=[rr.TimeColumn("node", sequence=np.asarray(indices, dtype=np.int64)),
                     rr.TimeColumn("time", timestamp=np.asarray(t_ns).astype("datetime64[ns]"))],
            columns=rr.Points2D.columns(positions=np.concatenate(pts)).partition(lengths))

    def scalars(self, entity: str, nodes: np.ndarray, values: np.ndarray,
                t_ns: np.ndarray | None = None, *, name: str | None = None,
                color: tuple[int, int, int] | None = None) -> None:
        """A per-node series on the `node` (and `time`) timeline, in one columnar send."""
        if not self.enabled:
            return
        rr = self.rr
        v = np.asarray(values, dtype=float)
        ok = np.isfinite(v)
        if not ok.any():
            return
        idx = [rr.TimeColumn("node", sequence=np.asarray(nodes)[ok].astype(np.int64))]
        if t_ns is not None:
            idx.append(rr.TimeColumn("time", timestamp=np.asarray(t_ns)[ok].astype("datetime64[ns]")))
        self.rec.log(entity, rr.SeriesLines(names=name or entity.split("/")[-1],
                                            colors=color, widths=1.5), static=True)
        self.rec.send_columns(entity, indexes=idx, columns=rr.Scalars.columns(scalars=v[ok]))

    def trajectory(self, prefix: str, positions: np.ndarray, *, density: np.ndarray | None = None,
                   featureless: np.ndarray | None = None, labels: list[str] | None = None,
                   color: tuple[int, int, int] = (200, 200, 200)) -> None:
        """Path (LineStrips2D) and nodes (Points2D) of a trajectory, static."""
        if not self.enabled:
            return
        rr = self.rr
        p = np.asarray(positions, dtype=float)[:, :2]
        self._at(None, None)
        self.rec.log(f"{prefix}/path", rr.LineStrips2D([p], colors=[color], radii=0.01), static=True)
        colors = density_colors(density, featureless) if density is not None else None
        self.rec.log(f"{prefix}/nodes", rr.Points2D(p, radii=0.025, colors=colors, labels=labels,
                                                    show_labels=False), static=True)

    def vehicle(self, nodes: np.ndarray, t_ns: np.ndarray, positions: np.ndarray) -> None:
        """`world/flown/vehicle`: the current node on the timelines (columnar)."""
        if not self.enabled:
            return
        rr = self.rr
        p = np.asarray(positions, dtype=float)[:, :2]
        self.rec.log("world/flown/vehicle", rr.Points2D.from_fields(radii=0.08,
                                                                      colors=[(255, 160, 0)]),
                     static=True)
        self.rec.send_columns(
            "world/flown/vehicle",
            indexes=[rr.TimeColumn("node", sequence=np.asarray(nodes, dtype=np.int64)),
                     rr.TimeColumn("time", timestamp=np.asarray(t_ns).astype("datetime64[ns]"))],
            columns=rr.Points2D.columns(positions=p))

    def links(self, entity: str, positions: np.ndarray, links: np.ndarray,
              color: tuple[int, int, int, int]) -> None:
        """Camera links as line segments, static."""
        if not self.enabled or not len(links):
            return
        p = np.asarray(positions, dtype=float)[:, :2]
        segs = np.stack([p[links[:, 0]], p[links[:, 1]]], axis=1)
        self._at(None, None)
        self.rec.log(entity, self.rr.LineStrips2D(segs, colors=[color], radii=0.004), static=True)

    def ellipses(self, entity: str, positions: np.ndarray, cov: np.ndarray, std: np.ndarray,
                 scale: float) -> None:
        """1-sigma ellipses (scaled by `scale`), coloured by std (plasma), static."""
        if not self.enabled or not len(positions):
            return
        from matplotlib import colormaps

        strips = ellipse_strips(positions, cov, scale)
        s = np.asarray(std, dtype=float)
        x = np.clip(s / max(np.nanmax(s), 1e-300), 0, 1)
        colors = (colormaps["plasma"](x) * 255).astype(np.uint8)
        self._at(None, None)
        self.rec.log(entity, self.rr.LineStrips2D(list(strips), colors=colors, radii=0.006),
                     self.rr.AnyValues(ellipse_scale=float(scale)), static=True)

    def regions(self, bboxes: list, labels: list[str] | None = None) -> None:
        """`world/featureless`: region bounding boxes [x0, y0, x1, y1], metres."""
        if not self.enabled:
            return
        if not bboxes:
            return
        b = np.asarray(bboxes, dtype=float).reshape(-1, 4)
        self._at(None, None)
        self.rec.log("world/featureless", self.rr.Boxes2D(mins=b[:, :2], sizes=b[:, 2:] - b[:, :2],
                                                          colors=[(230, 40, 40)], labels=labels,
                                                          radii=0.02), static=True)

    def points(self, entity: str, positions: np.ndarray, color: tuple[int, int, int, int],
               radius: float = 0.03) -> None:
        if not self.enabled or not len(positions):
            return
        self._at(None, None)
        self.rec.log(entity, self.rr.Points2D(np.asarray(positions)[:, :2], colors=[color],
                                              radii=radius), static=True)

    def text(self, markdown: str) -> None:
        """`report`: the run's markdown summary."""
        if not self.enabled:
            return
        self._at(None, None)
        self.rec.log("report", self.rr.TextDocument(markdown, media_type=self.rr.MediaType.MARKDOWN),
                     static=True)

    # ------------------------------------------------------------------ end
    def close(self, ok: bool = True) -> Path | None:
        """Flush and disconnect; rename the .rrd into place if `ok` (else drop it)."""
        if not self.enabled:
            return None
        try:
            self.rec.flush(timeout_sec=20.0)
        except RuntimeError as exc:      # a live viewer went away; the file sink is unaffected
            self.warnings.append(f"Rerun viewer stream incomplete: {exc}")
        finally:
            self.rec.disconnect()
        if ok:
            self._stack.close()        # atomic rename
            return self.rrd_path
        self._stack.__exit__(RuntimeError, RuntimeError("aborted"), None)
        return None
