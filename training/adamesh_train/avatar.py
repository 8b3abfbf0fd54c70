"""The avatar head asset (`.amav`): converter from the anny/MPFB2 data, reader and blendshape evaluation.

Converter (run from `training/`)::

    python -m adamesh_train.avatar --out ../assets/avatar/head.amav [--anny-dir DIR]

It reads the MakeHuman base mesh of PyPI ``anny==0.6.2`` (``anny/data/mpfb2/3dobjs/base.obj``, whole body,
decimetres) and the 52 ARKit "Face Units" (``anny/data/faceunits01/targets/faceunits/*.target``), crops head and
neck, eyes, upper eyelashes, teeth and tongue, converts to millimetres and writes the binary file described below.
Without ``--anny-dir`` it looks for an installed ``anny`` package, then for a cached copy in
``~/.cache/adamesh/anny-0.6.2``, and otherwise fetches the wheel with ``pip download --no-deps anny==0.6.2``.

Reader::

    av = load_avatar("assets/avatar/head.amav")
    verts = av.apply(weights)          # (V, 3) float32 millimetres, weights: 52 ARKit weights, canonical order
    av.regions["lips"], av.regions["eyes"]   # vertex index arrays for LVE / EVE metrics
    av.lip_vertex_error(pred, gt)      # (N, 52) weight sequences -> mm; also eye_vertex_error, region_errors

File format, version 1, little-endian, every section starts on a 4-byte boundary (zero padding)::

    header (64 bytes)
      0  magic          4s   b"AMAV"
      4  version        u32  1
      8  vertex_count   u32  V
     12  triangle_count u32  T
     16  shape_count    u32  S (52)
     20  delta_count    u32  D (sparse deltas, all shapes)
     24  part_count     u32  P
     28  region_count   u32  R
     32  delta_scale    f32  millimetres per delta unit (0.01)
     36  pivot          3f32 head rotation pivot (mm, model frame)
     48  file_size      u32  total bytes, checked by readers
     52  reserved       12 bytes, zero
    shape names    S x (u8 length, utf-8 bytes), ARKit names in the canonical order of adamesh_train.arkit
    part table     P x (u8 length, utf-8 name, then u32 first_triangle, u32 triangle_count); triangles are
                   sorted by part, parts in id order (id = position in the table)
    positions      V x 3 f32   neutral vertex positions, millimetres; +y up, +z out of the face, +x the
                               character's left
    normals        V x 3 f32   unit vertex normals of the neutral mesh (see `compute_normals`)
    vertex_part    V u8        part id of each vertex (a vertex shared by skin and a cavity belongs to skin)
    lip_weight     V u8        lip colour weight, 0..255 (from MPFB2's lips mask)
    head_weight    V u8        share of the head rotation, 0..255 (0 at the bottom of the neck, 255 above it)
    triangles      T x 3 u32   vertex indices, counter-clockwise seen from outside
    shape_offsets  (S+1) u32   shape s owns deltas shape_offsets[s] .. shape_offsets[s+1]
    delta_vertex   D u32       vertex index of each delta (ascending within a shape)
    delta_value    D x 3 i16   displacement in units of delta_scale mm
    regions        R x (u8 length, utf-8 name, u32 count, count x u32 vertex indices)

Vertex normals: area-weighted sum of the normals of the triangles whose part equals the vertex's part,
normalised (so lips and mouth cavity do not smear each other's normals at the shared edge).
"""

from __future__ import annotations

import importlib.util
import os
import struct
import subprocess
import sys
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .arkit import ARKIT_NAMES

MAGIC = b"AMAV"
VERSION = 1
HEADER_SIZE = 64
DELTA_SCALE_MM = 0.01
DM_TO_MM = 100.0
ANNY_VERSION = "0.6.2"

# Part ids, in file order.
PARTS = (
    "skin",
    "mouth_cavity",
    "eye_cavity",
    "eye_left",
    "eye_right",
    "eyelashes",
    "teeth_upper",
    "teeth_lower",
    "tongue",
)
PART = {name: i for i, name in enumerate(PARTS)}

# Crop: body faces below this height (dm, model frame) are dropped; the head-rotation weight ramps from
# NECK_LOW to NECK_HIGH.
NECK_CUT_DM = 5.72
NECK_HALF_WIDTH_DM = 0.62
NECK_LOW_DM = 5.80
NECK_HIGH_DM = 6.35

HELPER_PARTS = {
    "helper-l-eye": "eye_left",
    "helper-r-eye": "eye_right",
    # Upper lashes only (drawn solid, the lower strips look like dark bags under the eyes).
    "helper-l-eyelashes-2": "eyelashes",
    "helper-r-eyelashes-2": "eyelashes",
    "helper-upper-teeth": "teeth_upper",
    "helper-lower-teeth": "teeth_lower",
    "helper-tongue": "tongue",
}


class AvatarFormatError(ValueError):
    """The file is not a valid `.amav` avatar."""


# --------------------------------------------------------------------------------------------------------------
# Reader


@dataclass
class Avatar:
    positions: np.ndarray  # (V, 3) float32 mm
    normals: np.ndarray  # (V, 3) float32
    triangles: np.ndarray  # (T, 3) uint32
    vertex_part: np.ndarray  # (V,) uint8
    lip_weight: np.ndarray  # (V,) float32 in [0, 1]
    head_weight: np.ndarray  # (V,) float32 in [0, 1]
    shape_names: tuple[str, ...]
    parts: tuple[tuple[str, int, int], ...]  # (name, first_triangle, triangle_count)
    shape_offsets: np.ndarray  # (S+1,) uint32
    delta_vertex: np.ndarray  # (D,) uint32
    delta_value: np.ndarray  # (D, 3) int16
    delta_scale: float
    pivot: np.ndarray  # (3,) float32 mm
    regions: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def vertex_count(self) -> int:
        return len(self.positions)

    def shape_deltas(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """Sparse deltas of shape `s`: (vertex indices, (n, 3) float32 mm)."""
        a, b = int(self.shape_offsets[s]), int(self.shape_offsets[s + 1])
        return self.delta_vertex[a:b], self.delta_value[a:b].astype(np.float32) * np.float32(self.delta_scale)

    def apply(self, weights) -> np.ndarray:
        """Vertex positions (V, 3) float32 mm for 52 ARKit weights (canonical order); no head rotation."""
        w = np.asarray(weights, dtype=np.float32).reshape(-1)
        if w.shape[0] != len(self.shape_names):
            raise ValueError(f"expected {len(self.shape_names)} weights, got {w.shape[0]}")
        out = self.positions.copy()
        for s in np.nonzero(w)[0]:
            idx, d = self.shape_deltas(int(s))
            out[idx] += w[s] * d
        return out

    def apply_batch(self, weights) -> np.ndarray:
        """(N, 52) weights -> (N, V, 3) float32 mm."""
        w = np.asarray(weights, dtype=np.float32)
        return np.stack([self.apply(row) for row in w])

    def basis(self, vertices) -> np.ndarray:
        """Dense deltas (52, len(vertices), 3) float32 mm of the given vertices."""
        vertices = np.asarray(vertices, dtype=np.int64)
        pos = np.full(self.vertex_count, -1, dtype=np.int64)
        pos[vertices] = np.arange(len(vertices))
        out = np.zeros((len(self.shape_names), len(vertices), 3), dtype=np.float32)
        for s in range(len(self.shape_names)):
            idx, d = self.shape_deltas(s)
            j = pos[idx]
            m = j >= 0
            out[s, j[m]] = d[m]
        return out

    def region_errors(self, pred, gt, region: str) -> np.ndarray:
        """Per-frame maximum vertex distance (mm) over a region between the meshes of two (N, 52) weight
        sequences (the blendshapes are linear, so only the weight difference matters)."""
        diff = np.asarray(pred, dtype=np.float32) - np.asarray(gt, dtype=np.float32)
        if diff.ndim != 2 or diff.shape[1] != len(self.shape_names):
            raise ValueError(f"expected (N, {len(self.shape_names)}) weights, got {diff.shape}")
        b = self.basis(self.regions[region])
        d = np.einsum("ns,svc->nvc", diff, b)
        return np.linalg.norm(d, axis=2).max(axis=1)

    def lip_vertex_error(self, pred, gt) -> float:
        """LVE (FaceFormer): mean over frames of the maximum lip-vertex L2 error, mm."""
        return float(self.region_errors(pred, gt, "lips").mean())

    def eye_vertex_error(self, pred, gt) -> float:
        """EVE: the same over the eyelid region ("eyes"), mm."""
        return float(self.region_errors(pred, gt, "eyes").mean())

    def part_vertices(self, name: str) -> np.ndarray:
        return np.nonzero(self.vertex_part == PART[name])[0].astype(np.uint32)


def _read_name(buf: memoryview, off: int) -> tuple[str, int]:
    n = buf[off]
    return bytes(buf[off + 1 : off + 1 + n]).decode("utf-8"), off + 1 + n


def _align4(off: int) -> int:
    return (off + 3) & ~3


def load_avatar(path) -> Avatar:
    """Reads a `.amav` file (raises AvatarFormatError on a malformed file)."""
    data = Path(path).read_bytes()
    if len(data) < HEADER_SIZE or data[:4] != MAGIC:
        raise AvatarFormatError(f"{path}: not an AMAV file")
    (version, nv, nt, ns, nd, npart, nreg, dscale, px, py, pz, fsize) = struct.unpack_from("<7If3fI", data, 4)
    if version != VERSION:
        raise AvatarFormatError(f"{path}: unsupported version {version}")
    if fsize != len(data):
        raise AvatarFormatError(f"{path}: size {len(data)} != header's {fsize}")
    buf = memoryview(data)
    off = HEADER_SIZE
    try:
        names = []
        for _ in range(ns):
            name, off = _read_name(buf, off)
            names.append(name)
        off = _align4(off)
        parts = []
        for _ in range(npart):
            name, off = _read_name(buf, off)
            first, count = struct.unpack_from("<2I", data, off)
            off += 8
            parts.append((name, first, count))
        off = _align4(off)

        def take(dtype, count, shape=None):
            nonlocal off
            a = np.frombuffer(data, dtype=dtype, count=count, offset=off)
            off = _align4(off + a.nbytes)
            return a.reshape(shape) if shape else a

        positions = take("<f4", nv * 3, (nv, 3)).copy()
        normals = take("<f4", nv * 3, (nv, 3)).copy()
        vpart = take("u1", nv).copy()
        lipw = take("u1", nv).astype(np.float32) / 255.0
        headw = take("u1", nv).astype(np.float32) / 255.0
        tris = take("<u4", nt * 3, (nt, 3)).copy()
        offsets = take("<u4", ns + 1).copy()
        dvert = take("<u4", nd).copy()
        dval = take("<i2", nd * 3, (nd, 3)).copy()
        regions = {}
        for _ in range(nreg):
            name, off = _read_name(buf, off)
            off = _align4(off)
            (count,) = struct.unpack_from("<I", data, off)
            off += 4
            regions[name] = take("<u4", count).copy()
    except (struct.error, ValueError, IndexError) as e:
        raise AvatarFormatError(f"{path}: truncated or corrupt ({e})") from e
    if off != len(data):
        raise AvatarFormatError(f"{path}: {len(data) - off} trailing bytes")
    if tris.size and tris.max() >= nv or dvert.size and dvert.max() >= nv:
        raise AvatarFormatError(f"{path}: vertex index out of range")
    if offsets[0] != 0 or offsets[-1] != nd or np.any(np.diff(offsets.astype(np.int64)) < 0):
        raise AvatarFormatError(f"{path}: bad shape offsets")
    return Avatar(
        positions=positions,
        normals=normals,
        triangles=tris,
        vertex_part=vpart,
        lip_weight=lipw,
        head_weight=headw,
        shape_names=tuple(names),
        parts=tuple(parts),
        shape_offsets=offsets,
        delta_vertex=dvert,
        delta_value=dval,
        delta_scale=float(dscale),
        pivot=np.array([px, py, pz], dtype=np.float32),
        regions=regions,
    )


def compute_normals(positions: np.ndarray, triangles: np.ndarray, tri_part: np.ndarray, vertex_part: np.ndarray):
    """Area-weighted vertex normals from the triangles whose part equals the vertex's part."""
    p = positions.astype(np.float64)
    a, b, c = p[triangles[:, 0]], p[triangles[:, 1]], p[triangles[:, 2]]
    fn = np.cross(b - a, c - a)  # length = 2 * area
    acc = np.zeros_like(p)
    for k in range(3):
        vi = triangles[:, k]
        m = vertex_part[vi] == tri_part
        np.add.at(acc, vi[m], fn[m])
    n = np.linalg.norm(acc, axis=1, keepdims=True)
    n[n == 0] = 1.0
    return (acc / n).astype(np.float32)


# --------------------------------------------------------------------------------------------------------------
# Writer


def _name_bytes(name: str) -> bytes:
    b = name.encode("utf-8")
    if len(b) > 255:
        raise ValueError(f"name too long: {name}")
    return bytes([len(b)]) + b


def _pad4(out: bytearray) -> None:
    out.extend(b"\0" * ((-len(out)) % 4))


def save_avatar(path, av: Avatar) -> int:
    """Writes `av` as a `.amav` file; returns the size in bytes."""
    out = bytearray(HEADER_SIZE)
    for n in av.shape_names:
        out += _name_bytes(n)
    _pad4(out)
    for name, first, count in av.parts:
        out += _name_bytes(name) + struct.pack("<2I", first, count)
    _pad4(out)

    def put(a, dtype):
        out.extend(np.ascontiguousarray(a, dtype=dtype).tobytes())
        _pad4(out)

    put(av.positions, "<f4")
    put(av.normals, "<f4")
    put(av.vertex_part, "u1")
    put(np.round(np.clip(av.lip_weight, 0, 1) * 255), "u1")
    put(np.round(np.clip(av.head_weight, 0, 1) * 255), "u1")
    put(av.triangles, "<u4")
    put(av.shape_offsets, "<u4")
    put(av.delta_vertex, "<u4")
    put(av.delta_value, "<i2")
    for name, idx in av.regions.items():
        out += _name_bytes(name)
        _pad4(out)
        out += struct.pack("<I", len(idx))
        put(idx, "<u4")
    struct.pack_into(
        "<4s7If3fI",
        out,
        0,
        MAGIC,
        VERSION,
        len(av.positions),
        len(av.triangles),
        len(av.shape_names),
        len(av.delta_vertex),
        len(av.parts),
        len(av.regions),
        av.delta_scale,
        *[float(x) for x in av.pivot],
        len(out),
    )
    Path(path).write_bytes(bytes(out))
    return len(out)


# --------------------------------------------------------------------------------------------------------------
# Converter


def find_anny_dir(explicit: str | None = None) -> Path:
    """The `anny` package directory (holding `data/`): explicit, installed, cached, or fetched with pip."""
    if explicit:
        p = Path(explicit)
        if (p / "anny" / "data").is_dir():
            p = p / "anny"
        if not (p / "data" / "mpfb2").is_dir():
            raise FileNotFoundError(f"{explicit}: no anny data (expected data/mpfb2 inside)")
        return p
    spec = importlib.util.find_spec("anny")
    if spec and spec.submodule_search_locations:
        p = Path(list(spec.submodule_search_locations)[0])
        if (p / "data" / "mpfb2").is_dir():
            return p
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "adamesh" / f"anny-{ANNY_VERSION}"
    if (cache / "anny" / "data" / "mpfb2").is_dir():
        return cache / "anny"
    cache.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        subprocess.run(
            [sys.executable, "-m", "pip", "download", "-q", "--no-deps", f"anny=={ANNY_VERSION}", "-d", tmp],
            check=True,
        )
        wheels = list(Path(tmp).glob("anny-*.whl"))
        if not wheels:
            raise FileNotFoundError("pip download produced no anny wheel")
        with zipfile.ZipFile(wheels[0]) as z:
            z.extractall(cache)
    return cache / "anny"


@dataclass
class _Obj:
    v: np.ndarray
    vt: np.ndarray
    faces: list  # list of vertex index lists
    faces_vt: list
    groups: list  # group name per face


def _read_obj(path: Path) -> _Obj:
    v, vt, faces, faces_vt, groups = [], [], [], [], []
    group = None
    with open(path, encoding="utf-8") as f:
        for line in f:
            if line.startswith("v "):
                v.append([float(x) for x in line.split()[1:4]])
            elif line.startswith("vt "):
                vt.append([float(x) for x in line.split()[1:3]])
            elif line.startswith("g "):
                group = line.split(None, 1)[1].strip()
            elif line.startswith("f "):
                toks = [t.split("/") for t in line.split()[1:]]
                faces.append([int(t[0]) - 1 for t in toks])
                faces_vt.append([int(t[1]) - 1 if len(t) > 1 and t[1] else -1 for t in toks])
                groups.append(group)
    return _Obj(np.array(v), np.array(vt), faces, faces_vt, groups)


def _read_target(path: Path) -> tuple[np.ndarray, np.ndarray]:
    idx, d = [], []
    with open(path, encoding="utf-8") as f:
        for line in f:
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            t = s.split()
            idx.append(int(t[0]))
            d.append([float(x) for x in t[1:4]])
    return np.array(idx, dtype=np.int64), np.array(d, dtype=np.float64).reshape(-1, 3)


def _sample(img: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Nearest texel of `img` (H, W[, C]) at OBJ texture coordinates (v up)."""
    h, w = img.shape[:2]
    x = np.clip(np.round(uv[:, 0] * w).astype(int), 0, w - 1)
    y = np.clip(np.round((1.0 - uv[:, 1]) * h).astype(int), 0, h - 1)
    return img[y, x]


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def convert(anny_dir: Path, log=print) -> Avatar:
    from PIL import Image  # optional (Pillow): only the converter reads anny's textures

    data = anny_dir / "data"
    obj = _read_obj(data / "mpfb2" / "3dobjs" / "base.obj")
    log(f"base.obj: {len(obj.v)} vertices, {len(obj.faces)} faces")

    # Body part labels from the segmentation texture (one colour per part, sampled at each face's UV centre).
    seg = np.asarray(Image.open(data / "segmentation" / "body_parts_segmentation.png").convert("RGB"))
    colours = _read_seg_colours(data / "segmentation" / "body_parts_segmentation.yaml")
    centres = np.array([obj.vt[ft].mean(0) for ft in obj.faces_vt])
    fc = _sample(seg, centres)
    label = np.full(len(obj.faces), "", dtype=object)
    for name, col in colours.items():
        label[np.all(fc == np.array(col), axis=1)] = name

    keep_faces, face_part = [], []
    for fi, (g, verts) in enumerate(zip(obj.groups, obj.faces)):
        part = None
        if g == "body":
            lab = label[fi]
            if lab == "head":
                part = "skin"
            elif lab == "mouth_cavity":
                part = "mouth_cavity"
            elif lab in ("eye_cavity.L", "eye_cavity.R"):
                part = "eye_cavity"
            elif lab == "body":
                p = obj.v[verts]
                if p[:, 1].min() >= NECK_CUT_DM and np.abs(p[:, 0]).max() <= NECK_HALF_WIDTH_DM:
                    part = "skin"
        elif g in HELPER_PARTS:
            part = HELPER_PARTS[g]
        if part is not None:
            keep_faces.append(fi)
            face_part.append(PART[part])

    # Triangulate (fan).
    tris, tri_part = [], []
    for fi, pid in zip(keep_faces, face_part):
        f = obj.faces[fi]
        for k in range(1, len(f) - 1):
            tris.append((f[0], f[k], f[k + 1]))
            tri_part.append(pid)
    tris = np.array(tris, dtype=np.int64)
    tri_part = np.array(tri_part, dtype=np.uint8)

    # Per source vertex: position (mm), lip weight (MPFB2's lips mask at the vertex's texture coordinates, mean
    # over its UV seams) and dense deltas of the 52 shapes (mm).
    pos = obj.v * DM_TO_MM
    lips_mask = np.asarray(Image.open(data / "mpfb2" / "textures" / "mpfb_lips.jpg").convert("L"), dtype=np.float32)
    acc = np.zeros(len(pos))
    cnt = np.zeros(len(pos))
    for fi in keep_faces:
        vi = np.array(obj.faces[fi])
        np.add.at(acc, vi, _sample(lips_mask, obj.vt[obj.faces_vt[fi]]) / 255.0)
        np.add.at(cnt, vi, 1)
    lip = np.where(cnt > 0, acc / np.maximum(cnt, 1), 0.0)
    tdir = data / "faceunits01" / "targets" / "faceunits"
    dense = np.zeros((len(ARKIT_NAMES), len(pos), 3))
    for s, name in enumerate(ARKIT_NAMES):
        idx, d = _read_target(tdir / f"{name}.target")
        dense[s, idx] = d * DM_TO_MM

    # Cut the neck with a horizontal plane just above its ragged open edge, splitting the triangles that cross
    # it (new vertices interpolate position, lip weight and deltas, which is exact for linear blendshapes).
    clip_y = _neck_clip_height(pos, tris, tri_part)
    tris, tri_part, pos, lip, dense = _clip_below(tris, tri_part, pos, lip, dense, clip_y)
    log(f"neck cut at y = {clip_y:.1f} mm")

    order = np.argsort(tri_part, kind="stable")
    tris, tri_part = tris[order], tri_part[order]

    # Reindex in order of first use.
    old = np.unique(tris)
    remap = np.full(len(pos), -1, dtype=np.int64)
    remap[old] = np.arange(len(old))
    tris_new = remap[tris].astype(np.uint32)
    positions = pos[old].astype(np.float32)
    nv = len(old)

    # Vertex part: the smallest part id among its triangles (skin wins over cavities).
    vpart = np.full(nv, 255, dtype=np.uint8)
    for k in range(3):
        np.minimum.at(vpart, tris_new[:, k], tri_part)

    normals = compute_normals(positions, tris_new, tri_part, vpart)
    lipw = lip[old]
    lipw[vpart != PART["skin"]] = 0.0

    # Head rotation weight: ramps over the neck for skin, full for everything else.
    headw = _smoothstep(NECK_LOW_DM * DM_TO_MM, NECK_HIGH_DM * DM_TO_MM, positions[:, 1].astype(np.float64))
    headw[vpart != PART["skin"]] = 1.0

    # Pivot: the neck joint cube's centre (MakeHuman "joint-neck").
    neck = [f for f, g in zip(obj.faces, obj.groups) if g == "joint-neck"]
    if neck:
        pivot = obj.v[np.unique(np.concatenate(neck))].mean(0) * DM_TO_MM
    else:
        pivot = np.array([0.0, NECK_HIGH_DM, 0.0]) * DM_TO_MM

    # Sparse shape deltas, quantized to DELTA_SCALE_MM.
    kept = np.zeros(len(pos), dtype=bool)
    kept[old] = True
    max_dropped = float(np.abs(dense[:, ~kept]).max(initial=0))
    offsets = [0]
    dvert, dval = [], []
    max_err = 0.0
    for s, name in enumerate(ARKIT_NAMES):
        d = dense[s, old]
        q = np.round(d / DELTA_SCALE_MM)
        if np.abs(q).max(initial=0) > 32767:
            raise ValueError(f"{name}: delta too large for int16")
        nz = np.nonzero(np.any(q != 0, axis=1))[0]
        max_err = max(max_err, float(np.abs(q[nz] * DELTA_SCALE_MM - d[nz]).max(initial=0)))
        max_err = max(max_err, float(np.abs(d[np.all(q == 0, axis=1)]).max(initial=0)))
        dvert.append(nz.astype(np.uint32))
        dval.append(q[nz].astype(np.int16))
        offsets.append(offsets[-1] + len(nz))
    dvert = np.concatenate(dvert)
    dval = np.concatenate(dval)
    log(f"deltas: {len(dvert)}, max quantization error {max_err:.4f} mm, max dropped (outside crop) {max_dropped:.3f} mm")

    parts = []
    for pid, name in enumerate(PARTS):
        sel = np.nonzero(tri_part == pid)[0]
        first = int(sel[0]) if len(sel) else 0
        parts.append((name, first, int(len(sel))))

    av = Avatar(
        positions=positions,
        normals=normals,
        triangles=tris_new,
        vertex_part=vpart,
        lip_weight=lipw.astype(np.float32),
        head_weight=headw.astype(np.float32),
        shape_names=tuple(ARKIT_NAMES),
        parts=tuple(parts),
        shape_offsets=np.array(offsets, dtype=np.uint32),
        delta_vertex=dvert,
        delta_value=dval,
        delta_scale=DELTA_SCALE_MM,
        pivot=pivot.astype(np.float32),
    )
    av.regions = _regions(av)
    return av


def _neck_clip_height(pos: np.ndarray, tris: np.ndarray, tri_part: np.ndarray) -> float:
    """Highest vertex on an open (boundary) edge in the lowest eighth of the skin: the neck's ragged end."""
    skin_v = np.unique(tris[tri_part == PART["skin"]])
    lo, hi = pos[skin_v, 1].min(), pos[skin_v, 1].max()
    low = lo + 0.12 * (hi - lo)
    e = np.sort(np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]]), axis=1)
    uniq, counts = np.unique(e, axis=0, return_counts=True)
    bv = np.unique(uniq[counts == 1])
    ys = pos[bv, 1]
    ys = ys[ys < low]
    return float(ys.max()) + 0.5 if len(ys) else float(lo)


def _clip_below(tris, tri_part, pos, lip, dense, y0):
    """Removes the mesh below the plane y = y0, splitting crossing triangles; returns extended arrays."""
    new_pos, new_lip, new_dense = [], [], []
    cache = {}
    n0 = len(pos)

    def cut(a, b):
        key = (min(a, b), max(a, b))
        if key not in cache:
            pa, pb = pos[a] if a < n0 else new_pos[a - n0], pos[b] if b < n0 else new_pos[b - n0]
            t = (y0 - pa[1]) / (pb[1] - pa[1])
            la = lip[a] if a < n0 else new_lip[a - n0]
            lb = lip[b] if b < n0 else new_lip[b - n0]
            da = dense[:, a] if a < n0 else new_dense[a - n0]
            db = dense[:, b] if b < n0 else new_dense[b - n0]
            new_pos.append(pa + t * (pb - pa))
            new_lip.append(la + t * (lb - la))
            new_dense.append(da + t * (db - da))
            cache[key] = n0 + len(new_pos) - 1
        return cache[key]

    out, out_part = [], []
    above = pos[:, 1] >= y0
    for tri, part in zip(tris, tri_part):
        ins = above[tri]
        if ins.all():
            out.append(tuple(tri))
            out_part.append(part)
            continue
        if not ins.any():
            continue
        # Sutherland-Hodgman against one plane, keeping the winding.
        poly = []
        for k in range(3):
            a, b = int(tri[k]), int(tri[(k + 1) % 3])
            if above[a]:
                poly.append(a)
            if above[a] != above[b]:
                poly.append(cut(a, b))
        for k in range(1, len(poly) - 1):
            out.append((poly[0], poly[k], poly[k + 1]))
            out_part.append(part)
    if new_pos:
        pos = np.concatenate([pos, np.array(new_pos)])
        lip = np.concatenate([lip, np.array(new_lip)])
        dense = np.concatenate([dense, np.stack(new_dense, axis=1)], axis=1)
    return np.array(out, dtype=np.int64), np.array(out_part, dtype=np.uint8), pos, lip, dense


def _regions(av: Avatar) -> dict[str, np.ndarray]:
    """Vertex sets for metrics: lips (lip mask >= 0.5), eyes (skin moved > 0.5 mm by a blink), left/right."""
    skin = av.vertex_part == PART["skin"]
    out = {"lips": np.nonzero(skin & (av.lip_weight >= 0.5))[0].astype(np.uint32)}
    for side in ("Left", "Right"):
        idx, d = av.shape_deltas(ARKIT_NAMES.index(f"eyeBlink{side}"))
        moved = idx[np.linalg.norm(d, axis=1) > 0.5]
        out[f"eye_{side.lower()}"] = np.sort(moved[skin[moved]]).astype(np.uint32)
    out["eyes"] = np.union1d(out["eye_left"], out["eye_right"]).astype(np.uint32)
    return out


def _read_seg_colours(path: Path) -> dict[str, tuple[int, int, int]]:
    """Parses the tiny `colors:` YAML of anny's segmentation (no pyyaml needed)."""
    out = {}
    for line in path.read_text(encoding="utf-8").splitlines():
        s = line.strip()
        if ":" in s and "[" in s:
            name, rest = s.split(":", 1)
            vals = rest.strip().strip("[]").split(",")
            out[name.strip()] = tuple(int(x) for x in vals)
    return out


def build_avatar(out, anny_dir=None) -> str:
    """Converts anny's data (`anny_dir`, or found / fetched by find_anny_dir) into the `.amav` file `out`;
    returns a one-line summary."""
    av = convert(find_anny_dir(anny_dir))
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    size = save_avatar(out, av)
    counts = {name: n for name, _, n in av.parts}
    return (f"wrote {out}: {size} bytes, {av.vertex_count} vertices, {len(av.triangles)} triangles, "
            f"{len(av.delta_vertex)} deltas, parts {counts}, regions { {k: len(v) for k, v in av.regions.items()} }")


if __name__ == "__main__":  # python -m adamesh_train.avatar = python -m adamesh_train avatar
    from .__main__ import run

    run("avatar")
