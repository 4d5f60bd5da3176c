"""Write the recording behind docs/mosaic-viewer.png: a simulated mission's mosaic under the
2-D map layers, in both Rerun forms of replay.mosaic.rerun_view.

    .venv/bin/python docs/mosaic_viewer_demo.py out/mosaic-viewer.rrd

Left, the project's kind of map (Spatial2DView of `world`): mosaic tiles as images with draw
order -100, then the path and nodes, the links coloured by photometric agreement (green
agree, red disagree, grey not scored or uncertain) and the featureless nodes' footprints.
One node (the 40th) is placed 25 cm off on purpose, as a false registration would: its image
is visibly misplaced and its links are red. Right, the alternative: mesh tiles at z = -0.01
in a Spatial3DView looking straight down, with the same layers as 3-D primitives at z = 0
(2-D primitives are not drawn in a 3-D view).
"""
from __future__ import annotations

import sys

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from replay.mosaic import build_mosaic, footprint_polygons
from replay.mosaic.rerun_view import log_footprints, log_mosaic
from replay.sim.mission import MissionConfig, make_seabed, plan_mission, render_image
from replay.vision.pairs import candidate_pairs


def main(path: str) -> None:
    cfg = MissionConfig(nodes=150, d=0.3, h=0.6, line_length=6.0, image_size=(320, 240), seed=5,
                        featureless=((2.0, 1.0, 3.6, 1.6),))
    plan = plan_mission(cfg)
    seabed = make_seabed(plan)
    poses = plan.img_pose.copy()
    poses[40, :2] += (0.15, 0.2)                                  # a wrong pose
    links = candidate_pairs(plan.img_pose[:, :2], 0.6 * cfg.c_thresh)
    frames = ((i, render_image(plan, seabed, i), poses[i], cfg.scene_depth) for i in range(cfg.nodes))
    mosaic = build_mosaic(frames, cfg.fov, links=links)
    q = mosaic.quality
    print(f"median NCC {q.median:.3f}, {q.disagree.sum()} of {len(links)} links disagree: "
          f"{links[q.disagree].tolist()}")
    featureless = [i for i in range(cfg.nodes) if seabed.in_featureless(*plan.img_pose[i, :2])]
    polys = footprint_polygons(poses[featureless], cfg.scene_depth, cfg.fov, cfg.image_size)

    centre = poses[:, :2].mean(axis=0)
    rec = rr.RecordingStream("survey-replay-mosaic-demo")
    rec.save(path, default_blueprint=rrb.Blueprint(rrb.Horizontal(
        rrb.Spatial2DView(origin="world", name="Spatial2DView: image tiles (draw order -100) under 2-D layers"),
        rrb.Spatial3DView(origin="world3d", name="Spatial3DView from above: Mesh3D tiles at z=-0.01, 3-D layers at z=0",
                          eye_controls=rrb.EyeControls3D(position=(*centre, 10.0), look_target=(*centre, 0.0),
                                                         eye_up=(0.0, 1.0, 0.0))),
    ), collapse_panels=True))
    log_mosaic(rec, mosaic, entity="world/mosaic", form="image")
    log_mosaic(rec, mosaic, entity="world3d/mosaic", form="mesh")
    colours = np.where(q.disagree[:, None], [[230, 30, 30, 255]],
                       np.where((np.isfinite(q.ncc) & ~q.uncertain)[:, None], [[40, 200, 60, 255]],
                                [[150, 150, 150, 255]]))
    segs = poses[links][:, :, :2]
    p = poses[:, :2]
    rec.log("world/links", rr.LineStrips2D(list(segs), colors=colours, radii=0.006), static=True)
    rec.log("world/path", rr.LineStrips2D([p], colors=[(255, 200, 0)], radii=0.01), static=True)
    rec.log("world/nodes", rr.Points2D(p, radii=0.025, colors=[(0, 180, 255)]), static=True)
    log_footprints(rec, "world/featureless_footprints", polys)
    z0 = lambda a: np.concatenate([a, np.zeros(a.shape[:-1] + (1,))], axis=-1)
    rec.log("world3d/links", rr.LineStrips3D(list(z0(segs)), colors=colours, radii=0.006), static=True)
    rec.log("world3d/path", rr.LineStrips3D([z0(p)], colors=[(255, 200, 0)], radii=0.01), static=True)
    rec.log("world3d/nodes", rr.Points3D(z0(p), radii=0.025, colors=[(0, 180, 255)]), static=True)
    rec.log("world3d/featureless_footprints",
            rr.LineStrips3D(list(z0(np.concatenate([polys, polys[:, :1]], axis=1))), colors=[(230, 60, 60)],
                            radii=0.006), static=True)
    rec.flush()
    rec.disconnect()
    mosaic.close()


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "mosaic-viewer.rrd")
