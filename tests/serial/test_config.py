"""Scene checking: every bad input is one SceneError naming the key and
the valid range."""
import pytest

from hgd_mpi.config import SCHEMA, SceneError, load_scene

BASE = {"domain": {"shape": [10, 8]}}


def scene(**sections):
    data = {"domain": dict(BASE["domain"])}
    for name, keys in sections.items():
        data.setdefault(name, {}).update(keys)
    return load_scene(data)


def error_of(**sections):
    with pytest.raises(SceneError) as info:
        scene(**sections)
    return str(info.value)


def test_defaults_fill_every_key():
    from hgd_mpi.schema import TABLE_ARRAYS
    sc = scene()
    for section, keys in SCHEMA.items():
        if section in TABLE_ARRAYS:         # arrays of tables: none unless given ...
            assert sc.data[section] == []
        else:
            assert set(sc.data[section]) == set(keys)
    assert sc.shape == (1, 8, 10) and sc.M == 100
    # ... and each table given gets every key of its section.
    sc = load_scene({"domain": {"shape": [10, 8]}, "outlet": [{"x": [0, 0.5], "y": [0, 0.5]}] * 2})
    assert [set(t) for t in sc.data["outlet"]] == [set(SCHEMA["outlet"])] * 2


def test_unknown_key_is_named_with_the_valid_keys():
    msg = error_of(physics={"nu_crit": 0.5})
    assert "nu_crit" in msg and "nu_cs" in msg and "[physics]" in msg


def test_unknown_section():
    msg = error_of(physic={"g": 1.0})
    assert "[physic]" in msg and "[physics]" in msg


def test_negative_size():
    msg = error_of(grains={"size": -1e-3})
    assert "size" in msg and "(0, 1000]" in msg


def test_negative_size_in_a_list():
    msg = error_of(grains={"distribution": "bidisperse", "sizes": [1e-3, -2e-3]})
    assert "sizes" in msg and "(0, 1000]" in msg


@pytest.mark.parametrize("value", [0.0, -0.1, 1.5])
def test_nu_cs_outside_0_1(value):
    msg = error_of(physics={"nu_cs": value})
    assert "nu_cs" in msg and "(0, 1]" in msg


def test_nu_cs_of_one_is_valid():
    assert scene(physics={"nu_cs": 1.0}).data["physics"]["nu_cs"] == 1.0


def test_time_step_needing_probability_above_one():
    msg = error_of(physics={"dt": 1.0})
    assert "dt" in msg and "> 1" in msg and "largest valid dt" in msg


def test_largest_valid_dt_is_accepted_and_P_stab_bound_holds():
    sc = scene(physics={"P_stab": 0.3})
    assert sc.max_p_up + 2 * sc.max_p_lat == pytest.approx(0.3, rel=1e-12)
    edge = scene(physics={"dt": sc.dt / 0.3})
    assert edge.max_p_up + 2 * edge.max_p_lat <= 1.0 + 1e-12


def test_bidisperse_uses_the_size_ratio_in_dt():
    mono = scene(grains={"size": 1e-3}, physics={"alpha": 0.0})
    bi = scene(grains={"distribution": "bidisperse", "sizes": [1e-3, 2e-3]}, physics={"alpha": 0.0})
    # max P_up = u dt/dy (s_max/s_min)^e: the ratio 2 halves dt.
    assert bi.dt == pytest.approx(mono.dt / 2, rel=1e-3)


def test_periodic_axis_needs_even_length():
    msg = error_of(domain={"shape": [9, 8], "boundary_x": "periodic"})
    assert "boundary_x" in msg and "even" in msg


@pytest.mark.parametrize("sections,words", [
    ({"domain": {"shape": [0, 8]}}, ["shape", "[1,"]),
    ({"domain": {"shape": [4, 4, 4, 4]}}, ["shape", "1–3 numbers"]),
    ({"domain": {"M": 1.5}}, ["M", "integer"]),
    ({"run": {"steps": -1}}, ["steps", "[0,"]),
    ({"physics": {"repose_angle": 90.0}}, ["repose_angle", "[0, 90)"]),
    ({"physics": {"P_stab": 1.2}}, ["P_stab", "(0, 1]"]),
    ({"initial": {"kind": "heap"}}, ["kind", '"filled"']),
    ({"initial": {"kind": "column", "x": [0.5, 0.2]}}, ["x", "low < high"]),
    ({"grains": {"distribution": "bidisperse", "fractions": [0.3, 0.3]}}, ["fractions", "add up to 1"]),
    ({"grains": {"distribution": "uniform", "s_min": 2e-3, "s_max": 1e-3}}, ["s_min", "s_max"]),
    ({"outlet": {"x": [0.4, 0.6]}}, ["[outlet]", "both"]),
    ({"decomposition": {"grid": [2]}}, ["grid", "expected 2"]),
    ({"run": {"plots": "yes"}}, ["plots", "true or false"]),
])
def test_bad_values(sections, words):
    msg = error_of(**sections)
    for w in words:
        assert w in msg, msg


def test_layers():
    sc = scene(initial={"kind": "layers", "layers": [
        {"y": [0.0, 0.5], "nu": 0.6},
        {"y": [0.5, 1.0], "nu": 0.4, "grains": {"size": 2e-3}}]})
    assert len(sc.regions) == 2 and sc.s_max == pytest.approx(2e-3, rel=1e-3)
    msg = error_of(initial={"kind": "layers", "layers": [{"y": [0, 1], "colour": 1}]})
    assert "colour" in msg


def test_toml_file_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[domain\nshape = 3")
    with pytest.raises(SceneError, match="not valid TOML"):
        load_scene(str(bad))
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(str(tmp_path / "missing.toml"))


def test_scene_round_trips_through_toml():
    sc = scene(initial={"kind": "layers", "layers": [{"y": [0.0, 0.5], "nu": 0.6}]},
               outlet={"x": [0.4, 0.6], "y": [0.0, 0.1]})
    again = load_scene(sc.to_toml())
    assert again.data == sc.data


def test_a_missing_file_without_toml_suffix_is_reported_as_a_file(tmp_path):
    with pytest.raises(SceneError, match="cannot read scene file"):
        load_scene(str(tmp_path / "no_such_scene"))
