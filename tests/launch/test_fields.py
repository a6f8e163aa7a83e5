"""[output] fields and lattice_every under real mpirun (docs/output.md,
"Fields"): the fields are byte-identical on 1, 2, 3 ranks and a 2x2 grid,
the flux in the file conserves grains exactly, XDMF shows every field on
the grid (velocity as a Vector), the velocity map is drawn, the lattice is
written only in the snapshots lattice_every asks for (also across a
restart), and a bad field name is one clear error."""
import xml.etree.ElementTree as ET

import h5py
import numpy as np
import pytest

from .mpijobs import hgd, mpirun, run_on_grids, write_scene

FIELDS = ("velocity", "flux", "swap_rate", "shear_rate")
STRESS = ("stress_sigma_xx", "stress_sigma_yy", "stress_sigma_xy")

# Grains cross every rank boundary: a periodic x axis, walls along y, void
# migration with segregation and mixing (the grain-pair kernel's swaps);
# the propagation stress model sweeps across the ranks.
SCENE = """
[domain]
shape = [22, 15]
M = 24
boundary_x = "periodic"
[physics]
nu_cs = 0.55
repose_angle = 25.0
alpha = 3.0
[grains]
distribution = "bidisperse"
sizes = [0.001, 0.002]
fractions = [0.5, 0.5]
[initial]
kind = "layers"
[[initial.layers]]
y = [0.0, 0.5]
nu = 0.45
[[initial.layers]]
y = [0.5, 1.0]
nu = 0.8
[kinematics]
profile = "constant"
shear_rate = 5.0
[segregation]
S = 0.0005
[mixing]
[stress]
model = "propagation"
[run]
steps = 300
snapshot_every = 100
seed = 20261214
plots = false
progress = false
[output]
fields = ["velocity", "flux", "swap_rate", "shear_rate", "stress"]
"""


def read(folder, names):
    with h5py.File(folder / "snapshots.h5", "r") as f:
        n = int(f.attrs["n_snapshots"])
        out = {name: np.asarray(f[name][:]) for name in names if name in f}
        out["n"] = n
        out["datasets"] = set(f)
    return out


def run(tmp_path, text, tag, ranks=2, *extra):
    scene = write_scene(tmp_path / f"{tag}.toml", text)
    out = tmp_path / f"out_{tag}"
    r = mpirun(ranks, hgd("run", scene, "--output", out, *extra))
    assert r.returncode == 0, r.stderr[-3000:]
    return out


def divergence(flux):
    """Net grains leaving each cell (periodic x, walls along y) from the
    counts through its +x and +y faces."""
    fx, fy = flux[..., 0], flux[..., 1]
    below_y = np.concatenate([np.zeros_like(fy[:, :1]), fy[:, :-1]], axis=1)
    return fx - np.roll(fx, 1, axis=2) + fy - below_y


def test_fields_are_byte_identical_on_any_rank_count_and_conserve_grains(tmp_path):
    scene = write_scene(tmp_path / "s.toml", SCENE)
    names = FIELDS + STRESS + ("lattice", "field_steps", "grains")
    results = run_on_grids(scene, tmp_path, read=lambda out: read(out, names))
    ref = results[(1, None)]
    assert ref["n"] == 4 and list(ref["field_steps"]) == [0, 100, 100, 100]
    # Something moved, swapped and sheared, or the comparison proves nothing.
    assert np.abs(ref["flux"][1:]).sum() > 100
    assert np.nanmax(ref["swap_rate"][1:]) > 0 and np.nanmax(ref["shear_rate"][1:]) > 0
    assert np.isfinite(ref["velocity"][1:]).mean() > 0.3
    assert ref["stress_sigma_yy"][-1].max() > 0 and np.abs(ref["stress_sigma_xy"][-1]).max() > 0
    for key, res in results.items():
        for name in names:
            assert res[name].dtype == ref[name].dtype
            assert res[name].tobytes() == ref[name].tobytes(), f"{name} differs on {key}"
    # The integer face counts are the whole story of every column's count.
    counts = np.count_nonzero(ref["lattice"], axis=-1).astype(np.int64)
    for t in range(1, ref["n"]):
        assert np.array_equal(counts[t] - counts[t - 1], -divergence(ref["flux"][t])), f"snapshot {t}"


def test_xdmf_shows_every_field_and_the_velocity_is_drawn(tmp_path):
    out = run(tmp_path, SCENE.replace("plots = false", "plots = true"), "xdmf")
    root = ET.parse(out / "snapshots.xdmf").getroot()
    grids = root.findall(".//Grid[@GridType='Uniform']")
    assert len(grids) == 4
    with h5py.File(out / "snapshots.h5", "r") as f:
        for t, grid in enumerate(grids):
            attrs = {a.get("Name"): a for a in grid.findall("Attribute")}
            assert set(attrs) == {"nu", "mean_size", *FIELDS, *STRESS}
            for name, attr in attrs.items():
                vector = name in ("velocity", "flux")
                assert attr.get("AttributeType") == ("Vector" if vector else "Scalar")
                assert attr.get("Center") == "Cell"
                slab = attr.find("DataItem")
                assert slab.get("Dimensions") == "1 15 22" + (" 3" if vector else "")
                start, source = slab.findall("DataItem")
                assert start.text.split()[0] == str(t)
                file_name, path = source.text.strip().split(":")
                assert file_name == "snapshots.h5" and f[path].shape == (4, 1, 15, 22) + ((3,) if vector else ())
                assert source.get("Dimensions") == " ".join(map(str, f[path].shape))
                assert source.get("NumberType") == ("Int" if f[path].dtype.kind == "i" else "Float")
                assert source.get("Precision") == str(f[path].dtype.itemsize)
    plots = out / "plots"
    for name in ("velocity", "swap_rate", "shear_rate") + STRESS:
        # Snapshot 0 has an empty window: maps of snapshots 1-3.
        drawn = sorted(p.name for p in plots.glob(f"{name}_*.png"))
        assert drawn == [f"{name}_{t:04d}.png" for t in (1, 2, 3)], drawn
        assert all((plots / p).stat().st_size > 5000 for p in drawn)


LATTICE_EVERY = SCENE.replace("steps = 300\nsnapshot_every = 100", "steps = 320\nsnapshot_every = 50")


def test_lattice_every_writes_the_lattice_only_where_asked(tmp_path):
    every = run(tmp_path, LATTICE_EVERY.replace("[output]", "[output]\nlattice_every = 1"), "every")
    second = run(tmp_path, LATTICE_EVERY.replace("[output]", "[output]\nlattice_every = 2"), "second")
    never = run(tmp_path, LATTICE_EVERY.replace("[output]", "[output]\nlattice_every = 0"), "never")
    names = ("lattice", "lattice_index", "nu", "step") + FIELDS
    ref, got, none = read(every, names), read(second, names), read(never, names)
    assert ref["n"] == got["n"] == none["n"] == 8          # steps 0, 50, ..., 300, 320
    assert list(ref["lattice_index"]) == list(range(8))
    # Every second snapshot, and the last one.
    assert list(got["lattice_index"]) == [0, 2, 4, 6, 7]
    assert got["lattice"].shape == (5, 1, 15, 22, 24)
    assert got["lattice"].tobytes() == ref["lattice"][[0, 2, 4, 6, 7]].tobytes()
    assert "lattice" not in none["datasets"] and "lattice_index" not in none["datasets"]
    # Fields and nu are in every snapshot whatever lattice_every says.
    for res in (got, none):
        for name in ("nu", "step") + FIELDS:
            assert res[name].tobytes() == ref[name].tobytes(), name
    with h5py.File(second / "snapshots.h5", "r") as f:
        assert f.attrs["lattice_every"] == 2 and f.attrs["fields"] == ",".join(FIELDS + ("stress",))


def test_a_restart_continues_the_lattice_and_the_fields(tmp_path):
    text = LATTICE_EVERY.replace("[output]", "[output]\nlattice_every = 3")
    whole = run(tmp_path, text, "whole")
    scene = write_scene(tmp_path / "parts.toml", text)
    out = tmp_path / "out_parts"
    r = mpirun(2, hgd("run", scene, "--output", out, "--stop-after", "150"))
    assert r.returncode == 3, r.stderr[-3000:]
    r = mpirun(3, hgd("run", scene, "--output", out, "--restart", out / "checkpoints"))
    assert r.returncode == 0, r.stderr[-3000:]
    names = ("lattice", "lattice_index", "nu", "field_steps") + FIELDS + STRESS
    a, b = read(whole, names), read(out, names)
    assert list(a["lattice_index"]) == [0, 3, 6, 7]
    for name in names:
        assert a[name].tobytes() == b[name].tobytes(), name


@pytest.mark.parametrize("fields, words", [
    ('["velocity", "speed"]', ["[output] fields", "unknown name 'speed'",
                               "valid names: velocity, flux, swap_rate, shear_rate, stress"]),
    ('["stress"]', ["[output] fields", "needs [stress]"]),
])
def test_a_bad_field_is_one_clear_error(tmp_path, fields, words):
    scene = write_scene(tmp_path / "bad.toml", SCENE.replace(
        'fields = ["velocity", "flux", "swap_rate", "shear_rate", "stress"]', f"fields = {fields}").replace(
        '[stress]\nmodel = "propagation"\n', ""))
    r = mpirun(2, hgd("run", scene, "--output", tmp_path / "out"), timeout=120)
    errors = [line for line in r.stderr.splitlines() if line.startswith("hgd-mpi: error:")]
    assert r.returncode == 2 and len(errors) == 1, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    for w in words:
        assert w in errors[0], errors[0]
