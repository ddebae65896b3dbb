"""The FullFormer paper's published numbers (Table "tab:quant"; docs/reference.md, "The paper"), for
side-by-side reports. Values are exactly as printed; read the conventions before comparing.

Conventions of the published table (as far as the paper states them):
* MMD-CD is printed x10^3, COV-CD in %, both with Chamfer distance; 2048-point clouds.
* FullFormer's data lives in the toolkit frame [-0.5, 0.5] (our ``frame="none"``); the Diffusion baseline
  normalises each cloud's bbox to [-1, 1] (our ``bbox_pm1``), which makes MMD-CD 4x larger for the same
  shapes, so the baselines' rows were likely not computed in the same frame.
* JSD: the caption says "JSD are multiplied by 10^-1", which cannot hold for the printed values (0.42-4.67)
  since a base-2 JSD is at most 1 (x10^-1 would give <= 0.1). A positive power (x10^2, PointFlow's printing
  convention, or x10^1) is likely; the scale is therefore marked uncertain and our reports print JSD x10^2.
* The reference set (and so JSD) of the paper is the test split of each dataset; ours is whatever you pass.
"""
from __future__ import annotations

_FULLFORMER = {
    "ShapeNet Cars": (1.13, 29.72, 2.29),
    "ShapeNet Planes": (0.92, 37.37, 0.83),
    "ShapeNet Chairs": (3.79, 37.0, 1.06),
    "Full Cars": (0.93, 25.07, 2.72),
}

_BASELINES = {  # dataset -> model -> (MMD-CD x10^3, COV-CD %, JSD as printed)
    "ShapeNet Cars": {"GraphCNN-GAN": (3.18, 16, 4.67), "Diffusion": (1.4, 17.7, 2.21),
                      "PointFlow": (1.28, 29.67, 3.16)},
    "ShapeNet Planes": {"GraphCNN-GAN": (1.1, 31.09, 1.75), "Diffusion": (0.98, 36.73, 0.65),
                        "PointFlow": (1.41, 35.87, 1.06)},
    "ShapeNet Chairs": {"GraphCNN-GAN": (4.213, 33.5, 1.24), "Diffusion": (3.79, 36.2, 0.42),
                        "PointFlow": (4.19, 33.23, 0.82)},
    "Full Cars": {"GraphCNN-GAN": (2.32, 20, 3.81), "Diffusion": (1.24, 21.23, 2.83),
                  "PointFlow": (1.18, 24.85, 3.39)},
}

PAPER_NOTE = ("Paper values as printed (MMD-CD x10^3, COV-CD %, JSD at the paper's scale, whose caption "
              "'x10^-1' is inconsistent with the values; see fullformer.metrics.paper). The paper's frame is "
              "the toolkit frame [-0.5, 0.5] (frame='none'); bbox_pm1 gives 4x larger MMD for the same shapes.")


def paper_table(include_baselines: bool = False) -> list[dict]:
    """Published rows: [{"dataset", "model", "MMD-CD x1e3", "COV-CD %", "JSD (paper scale)"}, ...]."""
    rows = [{"dataset": d, "model": "FullFormer", "MMD-CD x1e3": v[0], "COV-CD %": v[1], "JSD (paper scale)": v[2]}
            for d, v in _FULLFORMER.items()]
    if include_baselines:
        for d, models in _BASELINES.items():
            for m, v in models.items():
                rows.append({"dataset": d, "model": m, "MMD-CD x1e3": v[0], "COV-CD %": v[1],
                             "JSD (paper scale)": v[2]})
    return rows
