"""Masks: solid walls inside the domain, from `[[mask]]` tables.

A masked cell holds no grain and no grain ever moves into or out of it
(docs/model.md, "Masks and outlets").  A cell is masked when its centre
lies inside any of the masks (their union).  Coordinates are fractions of
the domain: the centre of global cell (gy, gx) is ((gx + 0.5) / nx,
(gy + 0.5) / ny).

    box       x = [lo, hi], y = [lo, hi] (3-D: and z = [lo, hi], default the whole
              depth): the cells whose centres lie in all of them
    cylinder  3-D: a vertical round cylinder, axis at centre = [x, z] (fractions of
              width and depth), radius (fraction of the width), over y = [lo, hi]
              (default the whole height); side = "outside" (default) masks
              every cell whose centre lies outside it (a round silo's wall),
              "inside" the cells inside (a round post)
    polygon   vertices = [[x, y], ...] (3 or more, in [0, 1], not self-intersecting):
              the cells whose centres lie inside (even-odd rule)
    hopper    a centred outlet `outlet_width` wide (fraction of the domain width)
              at the bottom, two walls inclined `half_angle` degrees from the
              vertical up to `transition_height` (fraction of the height), a
              vertical silo above as wide as the hopper is there; the walls are
              everything outside that opening, within the band x = [lo, hi]
              (default the whole width; two bands give two hoppers side by side)
    image     file = a .npy array or a PNG image with one entry per cell, read as
              a picture (its first row is the top of the domain); non-zero
              (for a PNG: a non-zero mean of the colour channels) = wall.  It must
              have exactly (ny, nx) entries: no resampling, so that what the file
              shows is what the lattice gets.

In 3-D the kinds other than box and cylinder are prisms: the same (y, x)
mask at every z.  The centre of global cell (gz, gy, gx) lies at
((gx + 0.5) / nx, (gy + 0.5) / ny, (gz + 0.5) / nz).

Everything here is a function of the scene and of global indices: every
rank computes the same mask for any cell it asks about, its own block and
its halo, without talking to the others.
"""
import math
from pathlib import Path

import numpy as np

from .schema import FRACTION, Key, SceneError, cells_in

KINDS = ("box", "polygon", "hopper", "image", "cylinder")

MASK_KEYS = {
    "kind": Key("choice", None, "", "the shape of the wall (docs/model.md, \"Masks and outlets\")",
                choices=KINDS, required=True),
    "x": Key("range", None, "fraction of width", "box: its x extent; hopper: the band it fills "
             "(default the whole width)", length=(2,), default_text="box: required", **FRACTION),
    "y": Key("range", None, "fraction of height", "box: its y extent; cylinder: its height range "
             "(default the whole height)", length=(2,), default_text="box: required", **FRACTION),
    "z": Key("range", None, "fraction of depth", "box (3-D): its z extent (default the whole depth)",
             length=(2,), default_text="the whole depth", **FRACTION),
    "centre": Key("list", None, "fraction of width, depth", "cylinder: its axis [x, z]", length=(2,),
                  default_text="cylinder: required", **FRACTION),
    "radius": Key("float", None, "fraction of width", "cylinder: its radius (in cells: radius * nx)",
                  lo=0.0, lo_open=True, hi=10.0, default_text="cylinder: required"),
    "side": Key("choice", "outside", "", "cylinder: mask the cells outside it (a round silo) or inside it "
                "(a post)", choices=("outside", "inside")),
    "vertices": Key("points", None, "fraction of width, height", "polygon: its corners [[x, y], ...] "
                    "in order, not self-intersecting", length=tuple(range(3, 1025)),
                    default_text="polygon: required", **FRACTION),
    "half_angle": Key("float", None, "degrees", "hopper: angle of each inclined wall from the vertical",
                      lo=0.0, hi=90.0, hi_open=True, default_text="hopper: required"),
    "outlet_width": Key("float", None, "fraction of width", "hopper: width of the opening at the bottom",
                        lo=0.0, lo_open=True, hi=1.0, default_text="hopper: required"),
    "transition_height": Key("float", None, "fraction of height", "hopper: height where the inclined "
                             "walls end and the vertical silo walls begin", lo=0.0, lo_open=True, hi=1.0,
                             default_text="hopper: required"),
    "file": Key("str", None, "path", "image: a .npy array or a PNG, (ny, nx) entries, first row = top, "
                "non-zero = wall (relative to the scene file's folder)", default_text="image: required"),
}

# The keys each kind needs (all of them) and may have.
NEEDS = {"box": ("x", "y"), "polygon": ("vertices",), "hopper": ("half_angle", "outlet_width",
         "transition_height"), "image": ("file",), "cylinder": ("centre", "radius")}
MAY = {"box": ("x", "y", "z"), "polygon": ("vertices",), "hopper": ("half_angle", "outlet_width",
       "transition_height", "x"), "image": ("file",), "cylinder": ("centre", "radius", "y", "side")}


# ---------------------------------------------------------------- checks
def _segments_cross(p1, p2, p3, p4):
    """Do the closed segments p1p2 and p3p4 share a point?"""
    def orient(a, b, c):
        v = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])
        return 0 if abs(v) < 1e-15 else (1 if v > 0 else -1)

    def on(a, b, c):        # c on segment ab, given collinear
        return min(a[0], b[0]) - 1e-15 <= c[0] <= max(a[0], b[0]) + 1e-15 and \
            min(a[1], b[1]) - 1e-15 <= c[1] <= max(a[1], b[1]) + 1e-15

    o1, o2, o3, o4 = orient(p1, p2, p3), orient(p1, p2, p4), orient(p3, p4, p1), orient(p3, p4, p2)
    if o1 != o2 and o3 != o4:
        return True
    return ((o1 == 0 and on(p1, p2, p3)) or (o2 == 0 and on(p1, p2, p4)) or
            (o3 == 0 and on(p3, p4, p1)) or (o4 == 0 and on(p3, p4, p2)))


def self_intersection(vertices):
    """(i, j) of two edges of the closed polygon that touch although they
    are not neighbours, or share more than their corner; None if simple."""
    n = len(vertices)
    edges = [(vertices[i], vertices[(i + 1) % n]) for i in range(n)]
    for i in range(n):
        for j in range(i + 1, n):
            a, b = edges[i], edges[j]
            if j == i + 1 or (i == 0 and j == n - 1):
                # Neighbours share a corner; they may not fold back onto each other.
                shared = a[1] if j == i + 1 else a[0]
                other_a = a[0] if j == i + 1 else a[1]
                other_b = b[1] if j == i + 1 else b[0]
                v = ((other_a[0] - shared[0]) * (other_b[1] - shared[1]) -
                     (other_a[1] - shared[1]) * (other_b[0] - shared[0]))
                dot = ((other_a[0] - shared[0]) * (other_b[0] - shared[0]) +
                       (other_a[1] - shared[1]) * (other_b[1] - shared[1]))
                if abs(v) < 1e-15 and dot > 0:
                    return i, j
                continue
            if _segments_cross(a[0], a[1], b[0], b[1]):
                return i, j
    return None


def _scene_folder(scene):
    path = Path(scene.source)
    return path.parent if path.suffix == ".toml" and path.is_file() else Path.cwd()


def read_image(where, file, shape_yx, folder):
    """The wall array (ny, nx) of bools of an image mask, row 0 = bottom."""
    path = Path(file)
    if not path.is_absolute():
        path = folder / path
    if not path.is_file():
        raise SceneError(f"{where} file = {file!r}: no such file ({path})")
    try:
        if path.suffix.lower() == ".npy":
            data = np.load(path, allow_pickle=False)
        else:
            import matplotlib.image as mpimg
            data = mpimg.imread(path)
            if data.ndim == 3:
                data = data[..., :3].mean(axis=2)       # colour channels, alpha ignored
    except Exception as exc:              # any reader's error: one message
        raise SceneError(f"{where} file = {file!r}: cannot be read as a .npy array or a PNG image "
                         f"({type(exc).__name__}: {exc})") from None
    data = np.asarray(data)
    if data.ndim != 2 or not (np.issubdtype(data.dtype, np.number) or data.dtype == bool):
        raise SceneError(f"{where} file = {file!r}: expected a 2-D array of numbers with (ny, nx) = "
                         f"{shape_yx} entries, got shape {data.shape}, dtype {data.dtype}")
    if data.shape != tuple(shape_yx):
        raise SceneError(f"{where} file = {file!r} has {data.shape[0]} x {data.shape[1]} (rows x columns) "
                         f"entries; the lattice needs exactly (ny, nx) = {tuple(shape_yx)} (no resampling)")
    return np.ascontiguousarray(data[::-1] != 0), path


def check_masks(scene, tables):
    """The checked masks of a scene (a list of dicts, one per [[mask]]
    table, with an image's wall array under "wall").  tables: the tables
    as the schema checked them."""
    _, ny, nx = scene.shape
    out = []
    for n, m in enumerate(tables):
        where = f"{scene.source}: [[mask]] table {n + 1}"
        kind = m["kind"]
        for key in MASK_KEYS:
            if key not in ("kind", "side") and m[key] is not None and key not in MAY[kind]:
                raise SceneError(f"{where}: key {key!r} is not used by kind = \"{kind}\" "
                                 f"(it uses {', '.join(MAY[kind])})")
        for key in NEEDS[kind]:
            if m[key] is None:
                raise SceneError(f"{where}: kind = \"{kind}\" needs {key!r} ({MASK_KEYS[key].doc}; "
                                 f"{MASK_KEYS[key].range_text()})")
        if scene.ndim == 1 and kind != "box":
            raise SceneError(f"{where}: kind = \"{kind}\" needs a 2-D domain ([domain] shape = [nx, ny])")
        if kind == "cylinder" and scene.ndim != 3:
            raise SceneError(f"{where}: kind = \"cylinder\" needs a 3-D domain ([domain] shape = [nx, ny, nz])")
        if m["z"] is not None and scene.ndim != 3:
            raise SceneError(f"{where}: z = {m['z']}: a {scene.ndim}-D domain has no z axis")
        m = dict(m)
        if kind == "cylinder" and m["y"] is None:
            m["y"] = [0.0, 1.0]
        if kind == "polygon":
            bad = self_intersection(m["vertices"])
            if bad is not None:
                raise SceneError(f"{where} vertices = {m['vertices']}: the polygon intersects itself "
                                 f"(edges {bad[0] + 1} and {bad[1] + 1}); give its corners in order "
                                 f"around it")
            x = [v[0] for v in m["vertices"]]
            y = [v[1] for v in m["vertices"]]
            if (max(x) - min(x)) * (max(y) - min(y)) == 0.0:
                raise SceneError(f"{where} vertices = {m['vertices']}: the polygon has no area")
        if kind == "hopper" and m["x"] is None:
            m["x"] = [0.0, 1.0]
        if kind == "image":
            m["wall"], m["path"] = read_image(where, m["file"], (ny, nx), _scene_folder(scene))
        out.append(m)
    return out


# ---------------------------------------------------------------- geometry
def _inside_polygon(px, py, vertices):
    """Even-odd rule for points (px, py) (arrays, fractions)."""
    inside = np.zeros(np.broadcast(px, py).shape, dtype=bool)
    n = len(vertices)
    for i in range(n):
        x1, y1 = vertices[i]
        x2, y2 = vertices[(i + 1) % n]
        if y1 == y2:
            continue
        crosses = (py >= min(y1, y2)) & (py < max(y1, y2))
        x_at = x1 + (py - y1) * (x2 - x1) / (y2 - y1)
        inside ^= crosses & (px < x_at)
    return inside


def _hopper_wall(cx, cy, m, nx, ny):
    """Cells (centres cx, cy in cells) outside a hopper's opening within its band."""
    x0, x1 = cells_in(m["x"], nx)
    band = (cx - 0.5 >= x0) & (cx - 0.5 < x1)
    centre = 0.5 * (m["x"][0] + m["x"][1]) * nx
    half = 0.5 * m["outlet_width"] * nx
    top = m["transition_height"] * ny
    slope = math.tan(math.radians(m["half_angle"]))
    opening = half + np.minimum(cy, top) * slope
    return band & (np.abs(cx - centre) > opening)


def _wall_plane(masks, shape, gy, gx):
    """The masks that do not depend on z (all in 2-D), (len(gy), len(gx))."""
    _, ny, nx = shape
    gy = np.asarray(gy, dtype=np.int64)
    gx = np.asarray(gx, dtype=np.int64)
    cy = (gy[:, None] + 0.5) * np.ones((1, gx.size))
    cx = np.ones((gy.size, 1)) * (gx[None, :] + 0.5)
    wall = np.zeros((gy.size, gx.size), dtype=bool)
    for m in masks:
        kind = m["kind"]
        if kind == "box":
            if m["z"] is not None:
                continue
            (x0, x1), (y0, y1) = cells_in(m["x"], nx), cells_in(m["y"], ny)
            wall |= ((gy >= y0) & (gy < y1))[:, None] & ((gx >= x0) & (gx < x1))[None, :]
        elif kind == "polygon":
            wall |= _inside_polygon(cx / nx, cy / ny, m["vertices"])
        elif kind == "hopper":
            wall |= _hopper_wall(cx, cy, m, nx, ny)
        elif kind == "image":
            wall |= m["wall"][np.ix_(gy, gx)]
    return wall


def _depends_on_z(m):
    return m["kind"] == "cylinder" or (m["kind"] == "box" and m["z"] is not None)


def wall_cells(masks, shape, gz, gy, gx):
    """Masked cells (bools, (len(gz), len(gy), len(gx))) for the global
    indices gz, gy, gx (arrays of indices within the domain)."""
    nz, ny, nx = shape
    gz = np.asarray(gz, dtype=np.int64)
    gy = np.asarray(gy, dtype=np.int64)
    gx = np.asarray(gx, dtype=np.int64)
    wall = np.broadcast_to(_wall_plane(masks, shape, gy, gx), (gz.size, gy.size, gx.size)).copy()
    for m in masks:
        if not _depends_on_z(m):
            continue
        (y0, y1) = cells_in(m["y"], ny)
        in_y = ((gy >= y0) & (gy < y1))[None, :, None]
        if m["kind"] == "box":
            (x0, x1), (z0, z1) = cells_in(m["x"], nx), cells_in(m["z"], nz)
            wall |= (((gz >= z0) & (gz < z1))[:, None, None] & in_y
                     & ((gx >= x0) & (gx < x1))[None, None, :])
        else:
            # Distances in cells of x (the radius is a fraction of the width);
            # z in cells too, so a round silo is round on a cubic lattice.
            dx = (gx + 0.5) - m["centre"][0] * nx
            dz = (gz + 0.5) - m["centre"][1] * nz
            r2 = dz[:, None] ** 2 + dx[None, :] ** 2
            inside = (r2 <= (m["radius"] * nx) ** 2)[:, None, :]
            wall |= in_y & (~inside if m["side"] == "outside" else inside)
    return wall


def wall_rows(masks, shape, gy, gx):
    """Masked cells (bools, (len(gy), len(gx))) for the global rows gy and
    columns gx of the plane z = 0 (the whole mask in 2-D)."""
    return wall_cells(masks, shape, [0], gy, gx)[0]


def global_wall(scene):
    """The mask of the whole lattice, (ny, nx) bools in 1-D and 2-D, (nz,
    ny, nx) in 3-D (tests, plots and the checks; a run evaluates only its
    block: local_wall)."""
    nz, ny, nx = scene.shape
    wall = wall_cells(scene.masks, scene.shape, np.arange(nz), np.arange(ny), np.arange(nx))
    return wall if scene.ndim == 3 else wall[0]


def _global_index(local, offset, owned_lo, n, periodic):
    """Global indices of local padded indices (-1 beyond a wall)."""
    g = offset + np.asarray(local) - owned_lo
    if periodic:
        return g % n
    return np.where((g >= 0) & (g < n), g, -1)


def padded_wall(scene, decomp, rows_lo, rows_n):
    """uint8 (Lz, rows_n, Lx) for padded-y indices rows_lo .. rows_lo +
    rows_n - 1 of the block (they may extend past the halo) and every
    padded z and x column: 1 where the global cell is masked, 0 elsewhere
    and beyond a wall."""
    nz, ny, nx = scene.shape
    lz, _, lx = decomp.padded_shape
    owned = decomp.owned
    gz = _global_index(np.arange(lz), decomp.offset[0], owned[0, 0], nz, scene.periodic[0])
    gy = _global_index(np.arange(rows_lo, rows_lo + rows_n), decomp.offset[1], owned[1, 0], ny,
                       scene.periodic[1])
    gx = _global_index(np.arange(lx), decomp.offset[2], owned[2, 0], nx, scene.periodic[2])
    out = np.zeros((lz, rows_n, lx), dtype=np.uint8)
    iz, iy, ix = np.nonzero(gz >= 0)[0], np.nonzero(gy >= 0)[0], np.nonzero(gx >= 0)[0]
    if iz.size and iy.size and ix.size:
        out[np.ix_(iz, iy, ix)] = wall_cells(scene.masks, scene.shape, gz[iz], gy[iy], gx[ix])
    return out


def local_wall(scene, decomp):
    """uint8 of the padded block's shape: 1 for masked cells, halos included."""
    return padded_wall(scene, decomp, 0, decomp.padded_shape[1])


def check_coverage(scene):
    """Raise unless some cell is open (masks that cover every cell leave
    nothing to simulate).  Row strips, so a big lattice needs little memory;
    it stops at the first strip with an open cell."""
    nz, ny, nx = scene.shape
    strip = max(1, 4_000_000 // max(nx * nz, 1))
    for y0 in range(0, ny, strip):
        if not wall_cells(scene.masks, scene.shape, np.arange(nz), np.arange(y0, min(ny, y0 + strip)),
                          np.arange(nx)).all():
            return
    raise SceneError(f"{scene.source}: [[mask]] the masks cover every cell of the domain: nothing is left to "
                     f"simulate")
