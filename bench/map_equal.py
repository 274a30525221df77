"""Check: two `proprioslam map` output folders hold the same map (speed work must not change it).

Why: a speed change must leave every figure and every output file's content as it was. Files
are compared byte for byte first; where bytes differ, their numbers are compared to a relative
tolerance (default 1e-6) plus an absolute one at the files' printed resolution (1e-6 m), so
that a last-digit rounding flip is reported as such rather than as a different map. Timings
(`timing_s`) and the log path are skipped. The free-space polygons are compared as geometry
(same vertex set, symmetric-difference area), since a union may start its rings elsewhere.

    .venv/bin/python bench/map_equal.py REF_DIR NEW_DIR [--rtol 1e-6] [--atol 1e-6]

Exit 0 when equal, 1 with one line per difference otherwise.
"""

from __future__ import annotations

import argparse
import io
import json
import re
import sys
from pathlib import Path

import numpy as np

SKIP_REPORT_KEYS = {"timing_s", "log_path"}
_NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?|nan|inf")


def numbers_close(a: np.ndarray, b: np.ndarray, rtol: float, atol: float) -> str | None:
    """None when equal within tolerance, else a short description of the worst difference."""
    if a.shape != b.shape:
        return f"{a.size} vs {b.size} numbers"
    if a.size == 0:
        return None
    same = (np.isnan(a) & np.isnan(b)) | (a == b)  # equal infinities too (inf - inf is nan)
    with np.errstate(invalid="ignore"):
        diff = np.where(same, 0.0, np.abs(a - b))
    bound = atol + rtol * np.maximum(np.abs(a), np.abs(b))
    bad = ~(diff <= bound)
    if not bad.any():
        return None
    i = int(np.argmax(np.where(bad, diff, -1.0)))
    return f"{int(bad.sum())} numbers differ, worst {a[i]!r} vs {b[i]!r}"


def text_numbers(data: bytes) -> tuple[np.ndarray, bytes]:
    """All numbers of a text and the text with them blanked (the words must match exactly)."""
    nums = np.array([float(m) for m in _NUMBER.findall(data)], dtype=float)
    return nums, _NUMBER.sub(b"#", data)


def flatten(obj, prefix: str = "") -> dict[str, object]:
    """JSON value -> {path: leaf}."""
    out: dict[str, object] = {}
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.update(flatten(v, f"{prefix}/{k}"))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.update(flatten(v, f"{prefix}[{i}]"))
    else:
        out[prefix] = obj
    return out


def compare_json(a, b, rtol: float, atol: float, what: str) -> list[str]:
    fa, fb = flatten(a), flatten(b)
    problems = []
    if set(fa) != set(fb):
        only = sorted(set(fa) ^ set(fb))[:3]
        problems.append(f"{what}: keys differ ({len(set(fa) ^ set(fb))}, e.g. {only})")
    for key in sorted(set(fa) & set(fb)):
        va, vb = fa[key], fb[key]
        if isinstance(va, bool) or isinstance(vb, bool) or not isinstance(va, int | float):
            if va != vb:
                problems.append(f"{what}{key}: {va!r} vs {vb!r}")
            continue
        if not isinstance(vb, int | float):
            problems.append(f"{what}{key}: {va!r} vs {vb!r}")
            continue
        msg = numbers_close(np.array([va], float), np.array([vb], float), rtol, atol)
        if msg:
            problems.append(f"{what}{key}: {va!r} vs {vb!r}")
    return problems


def compare_report(pa: Path, pb: Path, rtol: float, atol: float) -> list[str]:
    a, b = json.loads(pa.read_text()), json.loads(pb.read_text())
    for d in (a, b):
        for k in SKIP_REPORT_KEYS:
            d.pop(k, None)
    # the report's figures are full doubles: relative tolerance only
    return compare_json(a, b, rtol, 0.0, "report.json:")


def compare_geojson(pa: Path, pb: Path, rtol: float, atol: float) -> list[str]:
    import shapely
    from shapely.geometry import shape

    fa = json.loads(pa.read_text())["features"]
    fb = json.loads(pb.read_text())["features"]
    if len(fa) != len(fb):
        return [f"map.geojson: {len(fa)} vs {len(fb)} features"]
    problems = []
    for x, y in zip(fa, fb, strict=True):
        name = f"map.geojson[{x['properties'].get('layer')}/{x['properties'].get('estimate')}]"
        if x["properties"].get("layer") == "free_space" and x["geometry"] != y["geometry"]:
            ga, gb = shape(x["geometry"]), shape(y["geometry"])
            ca = np.sort(shapely.get_coordinates(ga).round(6).view("f8,f8").ravel())
            cb = np.sort(shapely.get_coordinates(gb).round(6).view("f8,f8").ravel())
            sym = ga.symmetric_difference(gb).area
            if sym > 1e-9 or np.unique(ca).size != np.unique(cb).size:
                problems.append(f"{name}: geometry differs (sym diff {sym:.3g} m2)")
            px, py = dict(x["properties"]), dict(y["properties"])
            problems += compare_json(px, py, rtol, atol, name)
            continue
        problems += compare_json(x, y, rtol, atol, name)
    return problems


def compare_mcap(pa: Path, pb: Path, rtol: float, atol: float) -> list[str]:
    from mcap.reader import make_reader

    def messages(p: Path) -> list[tuple[str, int, bytes]]:
        with p.open("rb") as f:
            reader = make_reader(f)
            return [
                (ch.topic, m.log_time, m.data)
                for _, ch, m in reader.iter_messages(log_time_order=True)
            ]

    ma, mb = messages(pa), messages(pb)
    if len(ma) != len(mb):
        return [f"map.mcap: {len(ma)} vs {len(mb)} messages"]
    problems = []
    for (ta, la, da), (tb, lb, db) in zip(ma, mb, strict=True):
        if (ta, la) != (tb, lb):
            problems.append(f"map.mcap: message {ta}@{la} vs {tb}@{lb}")
        elif da != db:
            problems += compare_json(json.loads(da), json.loads(db), rtol, atol, f"map.mcap {ta}")
        if len(problems) > 5:
            break
    return problems


def compare_png(pa: Path, pb: Path) -> list[str]:
    from PIL import Image

    a = np.asarray(Image.open(io.BytesIO(pa.read_bytes())).convert("RGB"))
    b = np.asarray(Image.open(io.BytesIO(pb.read_bytes())).convert("RGB"))
    if a.shape != b.shape:
        return [f"occupancy.png: size {a.shape} vs {b.shape}"]
    n = int((a != b).any(axis=-1).sum())
    return [f"occupancy.png: {n} pixels differ"] if n else []


def compare_npz(pa: Path, pb: Path, rtol: float) -> list[str]:
    a, b = np.load(pa), np.load(pb)
    problems = []
    if set(a.files) != set(b.files):
        return [f"occupancy.npz: arrays {sorted(a.files)} vs {sorted(b.files)}"]
    for k in a.files:
        if a[k].shape != b[k].shape or not np.allclose(a[k], b[k], rtol=rtol, atol=0):
            problems.append(f"occupancy.npz: {k} differs")
    return problems


def compare_dirs(ref: Path, new: Path, rtol: float = 1e-6, atol: float = 1e-6) -> list[str]:
    """Every difference between two output folders (empty: the same map)."""
    names_a = {p.name for p in ref.iterdir()}
    names_b = {p.name for p in new.iterdir()}
    problems = [f"files differ: {sorted(names_a ^ names_b)}"] if names_a != names_b else []
    for name in sorted(names_a & names_b):
        pa, pb = ref / name, new / name
        if pa.read_bytes() == pb.read_bytes():
            continue
        if name == "report.json":
            problems += compare_report(pa, pb, rtol, atol)
        elif name == "map.geojson":
            problems += compare_geojson(pa, pb, rtol, atol)
        elif name == "map.mcap":
            problems += compare_mcap(pa, pb, rtol, atol)
        elif name.endswith(".png"):
            problems += compare_png(pa, pb)
        elif name.endswith(".npz"):
            problems += compare_npz(pa, pb, rtol)
        else:  # TUM, g2o, config.json: text
            na, wa = text_numbers(pa.read_bytes())
            nb, wb = text_numbers(pb.read_bytes())
            if wa != wb:
                problems.append(f"{name}: text differs beyond its numbers")
            msg = numbers_close(na, nb, rtol, atol)
            if msg:
                problems.append(f"{name}: {msg}")
    return problems


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ref", type=Path)
    ap.add_argument("new", type=Path)
    ap.add_argument("--rtol", type=float, default=1e-6)
    ap.add_argument("--atol", type=float, default=1e-6, help="printed resolution of the files")
    args = ap.parse_args()
    for d in (args.ref, args.new):
        if not d.is_dir():
            raise SystemExit(f"error: not a folder: {d}")
    problems = compare_dirs(args.ref, args.new, args.rtol, args.atol)
    same = sorted(
        p.name
        for p in args.ref.iterdir()
        if (args.new / p.name).is_file() and p.read_bytes() == (args.new / p.name).read_bytes()
    )
    print(f"byte-identical: {', '.join(same) or 'none'}")
    for p in problems:
        print(p)
    print("SAME MAP" if not problems else f"DIFFERENT: {len(problems)} problems")
    sys.exit(1 if problems else 0)


if __name__ == "__main__":
    main()
