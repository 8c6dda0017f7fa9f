#!/usr/bin/env python3
"""Check the files the vivid VM sent back (see run.sh and init.sh).

usage: check.py DIR FRAMES

Prints one line per check and a summary of what the driver negotiated;
exits 1 if any check fails. Standard library only.
"""

import json
import re
import sys
from pathlib import Path

FORMATS = ["GREY", "YUYV", "YVYU", "UYVY", "VYUY", "NV12", "NV21", "NV16",
           "NV61", "NV24", "NV42", "YU12", "YV12", "422P"]
PACKED = {"YUYV", "YVYU", "UYVY", "VYUY"}
STREAMS = {"grey": "GREY", "yuyv": "YUYV", "nv12": "NV12"}
W, H = 640, 360          # the grabs
SW, SH = 320, 180        # the streams

failures = []


def check(ok, what):
    print(("ok   " if ok else "FAIL ") + what)
    if not ok:
        failures.append(what)
    return ok


def read(d, name):
    p = d / name
    return p.read_text(errors="replace") if p.exists() else ""


def rc(d, name):
    try:
        return int(read(d, name + ".rc").strip())
    except ValueError:
        return None


def read_pgm(path):
    data = path.read_bytes()
    m = re.match(rb"P5\s+(\d+)\s+(\d+)\s+(\d+)\s", data)
    if not m:
        raise ValueError("not a binary PGM")
    w, h = int(m.group(1)), int(m.group(2))
    pix = data[m.end():]
    if len(pix) != w * h:
        raise ValueError(f"{len(pix)} samples for {w}x{h}")
    return w, h, [pix[y * w:(y + 1) * w] for y in range(h)]


def describe_numbers(err):
    """bytesperline and sizeimage from a 'stream: <describe>' line."""
    m = re.search(r"(\d+)x(\d+) (\S+), bytesperline (\d+), sizeimage (\d+)", err)
    return None if not m else {
        "width": int(m.group(1)), "height": int(m.group(2)), "format": m.group(3),
        "bytesperline": int(m.group(4)), "sizeimage": int(m.group(5))}


def check_stream(d, name, fourcc, frames):
    err = read(d, name + ".err")
    check(rc(d, name) == 0, f"{name}: quadmark stream exit status 0 (got {rc(d, name)}; "
          f"stderr: {err.strip().splitlines()[-1:] if err.strip() else ''})")
    lines = read(d, name + ".jsonl").splitlines()
    check(len(lines) >= 30, f"{name}: at least 30 frames processed (got {len(lines)})")
    check(len(lines) == frames, f"{name}: exactly --frames {frames} JSON lines (got {len(lines)})")
    seqs, bad = [], []
    for i, line in enumerate(lines):
        try:
            rec = json.loads(line)
            assert isinstance(rec, dict)
            assert rec["width"] == SW and rec["height"] == SH, "size"
            assert isinstance(rec["markers"], list), "markers"
            m = re.fullmatch(r"/dev/video0#(\d+)", rec["image"])
            assert m, "image name " + rec["image"]
            seqs.append(int(m.group(1)))
        except (ValueError, KeyError, AssertionError, TypeError) as e:
            bad.append(f"line {i + 1}: {e!r}")
    check(not bad, f"{name}: every JSON line well-formed, {SW}x{SH}, named /dev/video0#SEQ {bad[:3]}")
    check(all(b > a for a, b in zip(seqs, seqs[1:])),
          f"{name}: driver sequence numbers increase")
    desc = describe_numbers(err)
    check(desc is not None and desc["format"] == fourcc,
          f"{name}: negotiated {fourcc} ({desc})")
    stats_path = d / (name + ".stats.json")
    stats = None
    try:
        stats = json.loads(stats_path.read_text())
    except (OSError, ValueError) as e:
        check(False, f"{name}: statistics file {stats_path.name} readable JSON ({e})")
    if stats is not None:
        run = stats
        lat = stats.get("latency_ms", {})
        per = stats.get("per_frame", [])
        check(run.get("frames") == len(lines) and len(per) == len(lines),
              f"{name}: statistics cover every frame ({run.get('frames')}, {len(per)} rows)")
        check(isinstance(run.get("fps"), (int, float)) and run["fps"] > 0,
              f"{name}: fps > 0 ({run.get('fps')})")
        ok = all(isinstance(lat.get(k), (int, float)) for k in ("p50", "p99", "max"))
        check(ok and 0 <= lat["p50"] <= lat["p99"] <= lat["max"] < 60_000,
              f"{name}: latency 0 <= p50 <= p99 <= max < 60 s ({lat})")
        check(all(r.get("latency_ms", -1) >= r.get("estimate_ms", 0) >= 0 for r in per),
              f"{name}: every frame's latency covers its estimate time")
        check("error" not in run, f"{name}: no stream error recorded ({run.get('error')})")
        svg = stats_path.with_suffix(".svg")
        pads = desc is not None and desc["bytesperline"] > SW * (2 if fourcc in PACKED else 1)
        check(pads, f"{name}: the driver padded the rows ({desc})")
        check(svg.exists() and b"<svg" in svg.read_bytes()[:2000],
              f"{name}: histogram {svg.name} is an SVG")
    return desc, stats


def bar_row(rows):
    """The test pattern's bars: every row of the lower half must be the same."""
    lower = rows[len(rows) // 2:]
    return lower[0], all(r == lower[0] for r in lower)


def edges(row):
    return [x for x in range(1, len(row)) if abs(row[x] - row[x - 1]) > 8]


def main():
    d, frames = Path(sys.argv[1]), int(sys.argv[2])
    summary = {}

    # Every format's luma, against the driver's own colour bars.
    refs = {}
    for f in FORMATS:
        txt = read(d, f"grab-{f}.txt").strip()
        if not check(rc(d, f"grab-{f}") == 0 and txt,
                     f"grab {f}: captured ({read(d, f'grab-{f}.err').strip()[-200:]})"):
            continue
        info = dict(kv.split("=", 1) for kv in txt.split())
        summary[f] = info
        bpp = 2 if f in PACKED else 1
        check(int(info["bytesperline"]) > W * bpp,
              f"grab {f}: the driver pads rows (bytesperline {info['bytesperline']} > {W * bpp})")
        try:
            w, h, rows = read_pgm(d / f"grab-{f}.pgm")
        except (OSError, ValueError) as e:
            check(False, f"grab {f}: PGM readable ({e})")
            continue
        check((w, h) == (W, H), f"grab {f}: {W}x{H} luma ({w}x{h})")
        row, same = bar_row(rows)
        check(same, f"grab {f}: the bars are vertical (every lower-half row equal: stride honoured)")
        check(len(set(row)) >= 4 and len(edges(row)) >= 4,
              f"grab {f}: the luma shows the colour bars ({len(set(row))} levels, edges at {edges(row)[:8]})")
        # The YUV formats carry the same (limited-range) luma; GREY is
        # full range, with the same bars in the same order.
        key = "GREY" if f == "GREY" else "YUV"
        if key not in refs:
            refs[key] = (f, row)
        else:
            diff = max(abs(a - b) for a, b in zip(row, refs[key][1]))
            info["max_luma_diff_vs_" + refs[key][0]] = diff
            check(diff == 0, f"grab {f}: the same luma as {refs[key][0]} (max difference {diff})")
        if f != "GREY" and "GREY" in refs:
            g, y = refs["GREY"][1], row
            levels = lambda r: [r[x] for x in range(W // 16, W, W // 8)]
            order = lambda v: sorted(range(len(v)), key=lambda i: v[i])
            check(edges(g) == edges(y) and order(levels(g)) == order(levels(y)),
                  f"grab {f}: the bars of GREY, in the same places and order "
                  f"({levels(g)} vs {levels(y)})")

    # quadmark stream in three formats.
    for name, fourcc in STREAMS.items():
        desc, stats = check_stream(d, name, fourcc, frames)
        if desc:
            st = stats or {}
            summary["stream " + name] = dict(desc, frames=st.get("frames"), fps=st.get("fps"),
                                             dropped=st.get("dropped"),
                                             latency_ms=st.get("latency_ms"),
                                             estimate_ms=st.get("estimate_ms"))

    # Automatic format choice.
    auto = read(d, "auto.err")
    check(rc(d, "auto") == 0 and " GREY," in auto, f"auto: chooses GREY ({auto.strip()[:200]})")

    # Bad input: each fails with a message that names the cause.
    for name, pattern in [("missing", r"/dev/video9.*not found"),
                          ("notcapture", r"unsupported format.*not a video capture device"),
                          ("busy", r"busy")]:
        err = read(d, name + ".err")
        check(rc(d, name) not in (0, None, 101) and re.search(pattern, err, re.I | re.S),
              f"{name}: fails (status {rc(d, name)}) naming the cause /{pattern}/: {err.strip()[-200:]!r}")
    for name in ("missing", "notcapture", "busy", "disconnect"):
        check("panicked" not in read(d, name + ".err"), f"{name}: no panic")

    err = read(d, "disconnect.err")
    lines = read(d, "disconnect.jsonl").splitlines()
    check(rc(d, "disconnect") not in (0, None, 101, 124) and re.search(r"disconnected", err, re.I),
          f"disconnect: fails (status {rc(d, 'disconnect')}) naming the disconnect: {err.strip()[-300:]!r}")
    ok = True
    for line in lines:
        try:
            json.loads(line)
        except ValueError:
            ok = False
    check(len(lines) >= 5 and ok, f"disconnect: the {len(lines)} frames before it are on stdout, well-formed")
    try:
        st = json.loads((d / "disconnect.stats.json").read_text())
        check(st["frames"] == len(lines) and "disconnected" in st.get("error", ""),
              f"disconnect: statistics written, error recorded ({st.get('error')})")
    except (OSError, ValueError, KeyError) as e:
        check(False, f"disconnect: statistics written ({e})")

    print("summary: " + json.dumps(summary, indent=1))
    if failures:
        print(f"{len(failures)} checks failed", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
