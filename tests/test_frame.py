"""The coordinate convention: normalisation round trip, grid indices, grid_sample mapping."""
from __future__ import annotations

import numpy as np
import torch
import trimesh

from fullformer import frame


def test_normalize_mesh_round_trip(pymeshlab_meshes):
    from fullformer.meshio import load_mesh

    mesh = load_mesh(pymeshlab_meshes / "cow.obj")
    normed, tf = frame.normalize_mesh(mesh)
    lo, hi = normed.bounds
    assert np.isclose((hi - lo).max(), 1.0)
    assert np.allclose((hi + lo) / 2, 0.0, atol=1e-12)
    assert np.all(np.abs(normed.vertices) <= 0.5 + 1e-12)
    assert np.allclose(tf.to_source(normed.vertices), mesh.vertices)
    assert np.allclose(mesh.vertices, load_mesh(pymeshlab_meshes / "cow.obj").vertices)  # input untouched
    again = frame.FrameTransform.from_dict(tf.as_dict())
    assert np.allclose(again.to_frame(mesh.vertices), normed.vertices)


def test_nearest_node_index_and_back():
    r = 32
    nodes = frame.grid_node_coords(r)
    assert nodes[0] == -0.5 and nodes[-1] == 0.5
    pts = np.random.default_rng(0).uniform(-0.5, 0.5, size=(1000, 3))
    idx = frame.nearest_node_index(pts, r)
    back = frame.node_index_to_frame(idx, r)
    assert np.all(np.abs(back - pts) <= 0.5 / (r - 1) + 1e-12)
    assert np.array_equal(frame.nearest_node_index(np.array([[-0.6, 0.6, 0.0]]), r)[0], [0, r - 1, 16])


def test_grid_sample_coordinates_hit_the_right_voxel():
    """A volume laid out [ix, iy, iz] sampled at a node's frame position returns that node's value."""
    r = 9
    volume = torch.zeros(1, 1, r, r, r)
    node = (2, 5, 7)
    volume[0, 0, node[0], node[1], node[2]] = 1.0
    p = frame.node_index_to_frame(np.array([node]), r)
    g = torch.as_tensor(frame.to_grid_coords(p), dtype=torch.float32).view(1, 1, 1, 1, 3)
    val = torch.nn.functional.grid_sample(volume, g, align_corners=True)
    assert float(val) == 1.0


def test_cell_centers_row_major():
    k = 4
    c = frame.cell_centers(k)
    assert c.shape == (k ** 3, 3)
    assert np.allclose(c[0], [-0.375] * 3)
    assert np.allclose(c[1], [-0.375, -0.375, -0.125])  # iz varies fastest


def test_grid_units_are_twice_frame_units():
    """One node spacing in frame units, converted, moves grid_sample exactly one node (the NDF unit trap)."""
    assert frame.frame_to_grid_units(0.5) == 1.0 and frame.grid_to_frame_units(1.0) == 0.5
    r = 9
    volume = torch.arange(r, dtype=torch.float32).view(1, 1, r, 1, 1).expand(1, 1, r, r, r).contiguous()
    p0 = frame.node_index_to_frame(np.array([[3, 4, 4]]), r)
    g0 = torch.as_tensor(frame.to_grid_coords(p0), dtype=torch.float32).view(1, 1, 1, 1, 3)
    step = frame.frame_to_grid_units(1.0 / (r - 1))  # one node spacing along x, in grid units
    g1 = g0.clone()
    g1[..., 2] += step  # grid_sample's last coordinate is frame x
    v0, v1 = (float(torch.nn.functional.grid_sample(volume, g, align_corners=True)) for g in (g0, g1))
    assert v0 == 3.0 and abs(v1 - 4.0) < 1e-5


def test_degenerate_bbox_rejected():
    import pytest

    with pytest.raises(ValueError):
        frame.frame_transform_for(np.zeros((5, 3)))
    box = trimesh.creation.box(extents=(2, 1, 1))
    assert frame.normalize_mesh(box)[1].scale == 0.5
