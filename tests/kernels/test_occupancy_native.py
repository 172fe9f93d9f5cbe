"""The compiled occupancy lookup equals its PyTorch twin bit for bit: random grids of odd shapes, points inside,
outside, on the box faces, exactly half-way between nodes (rounding half to even), NaN and infinite, with and
without a validity mask; and a radiance model's render is the same with either."""

import pytest
import torch

from darenerf_plugin.kernels import native
from darenerf_plugin.models.occupancy import OccupancyGrid

pytestmark = pytest.mark.skipif(not native.available(), reason="native kernel not buildable here")


def _grid(shape, seed=0):
    g = OccupancyGrid()
    g.grid = torch.rand(shape, generator=torch.Generator().manual_seed(seed)) > 0.5
    g.updates.fill_(1)
    return g


def _points(shape, n, dtype, seed=1):
    gen = torch.Generator().manual_seed(seed)
    x = (torch.rand(n, 3, generator=gen, dtype=torch.float64) * 2.4 - 1.2).to(dtype)
    # exactly half-way between two nodes along each axis: torch.round rounds these half to even
    for axis, size in enumerate(shape):
        k = torch.arange(size - 1, dtype=torch.float64)
        x[: size - 1, axis] = ((2 * k + 1) / (size - 1) - 1).to(dtype)
    x[-8:] = torch.tensor([[-1, -1, -1], [1, 1, 1], [1, -1, 1], [float("nan"), 0, 0], [0, float("inf"), 0],
                           [0, 0, -float("inf")], [1.0000001, 0, 0], [-1.0000001, 0.5, 0.5]], dtype=torch.float64
                          ).to(dtype)
    return x


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("shape", [(7, 5, 9), (2, 2, 2), (64, 3, 17)])
def test_native_lookup_equals_the_reference_twin(shape, dtype):
    grid = _grid(shape)
    x = _points(shape, 20000, dtype)
    ref = grid.query_reference(x)
    assert torch.equal(grid.query(x), ref)
    valid = torch.rand(len(x), generator=torch.Generator().manual_seed(2)) > 0.3
    assert torch.equal(grid.query(x, valid), valid & ref)
    # batched (R, S, 3) points, as the renderer passes them
    assert torch.equal(grid.query(x[:19998].view(99, 202, 3), valid[:19998].view(99, 202)),
                       (valid & ref)[:19998].view(99, 202))
    assert not bool(grid.query(x[-5:-2]).any())  # NaN and infinite coordinates are unoccupied


def test_render_is_the_same_with_the_reference_lookup(dynamic_scene, tmp_path, monkeypatch):
    from darenerf_plugin.cli.train import build_config
    from darenerf_plugin.data.batch import RayBatch
    from darenerf_plugin.engine.pipeline import Pipeline

    cfg = build_config("hexplane", ["--data", str(dynamic_scene), "--output-dir", str(tmp_path / "run"),
                                    "--threads", "1", "--model.grid.init-voxels", str(24**3),
                                    "--model.grid.time-init", "4"])
    model = Pipeline(cfg, torch.device("cpu")).model
    model.eval()
    inner = model.field.density
    # a dense cube in the middle of the box over the field's own faint density: content the grid keeps
    model.field.density = lambda state, x, t: inner(state, x, t) + 30.0 * (x.abs().amax(-1) < 0.4).to(x.dtype)
    with torch.no_grad():
        assert model.update_occupancy(shrink=False, step=1)
    assert model.occupancy.active and 0.0 < float(model.occupancy.grid.float().mean()) < 1.0
    gen = torch.Generator().manual_seed(0)
    n = 400
    rays = RayBatch(origins=torch.randn(n, 3, generator=gen) * 0.3 + torch.tensor([0.0, 0.0, -3.0]),
                    dirs=torch.nn.functional.normalize(torch.randn(n, 3, generator=gen) * 0.2
                                                       + torch.tensor([0.0, 0.0, 1.0]), dim=-1),
                    times=torch.rand(n, generator=gen))
    occ = model.occupancy
    with torch.no_grad():
        fast = model.render(rays)
        monkeypatch.setattr(occ, "query", lambda x, valid=None: valid & occ.query_reference(x))
        slow = model.render(rays)
        monkeypatch.setattr(occ, "query", lambda x, valid=None: valid)
        unculled = model.render(rays)
    for k in ("rgb", "depth", "accumulation"):
        assert torch.equal(fast[k], slow[k])
    assert float(fast["accumulation"].max()) > 0.1  # the rays meet content ...
    assert not torch.equal(fast["accumulation"], unculled["accumulation"])  # ... and the grid culls some of it
