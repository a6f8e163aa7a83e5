"""[rotation], the drum in the lab frame, under mpirun: a scene it cannot
run is one clear error line and exit status 2 on every rank.  (Its rank
invariance runs in the drum's job pair: tests/launch/test_gravity.py.)"""
from .mpijobs import hgd, mpirun, write_scene
from .test_gravity import LAB_DRUM


def test_a_lab_frame_drum_without_a_closed_mask_is_one_clear_error(tmp_path):
    text = LAB_DRUM[:LAB_DRUM.index("[[mask]]")] + LAB_DRUM[LAB_DRUM.index("[run]"):]
    scene = write_scene(tmp_path / "bad.toml", text)
    r = mpirun(2, hgd("run", scene, "--output", tmp_path / "o"), timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = [ln for ln in r.stderr.splitlines() if "hgd-mpi: error:" in ln]
    assert len(lines) == 1 and "[rotation]" in lines[0] and "[[mask]]" in lines[0], r.stderr[-2000:]
