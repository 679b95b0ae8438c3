"""Property tests (hypothesis) of the input parsers: trajectory readers (CSV, TUM, JSON), the config
reader and the live-line parser. Any input either parses into something valid or raises an
InputError subclass with a short, one-line message: never another exception (issue 19)."""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
from hypothesis import HealthCheck, event, example, given, settings, strategies as st

from gimbalctl.config import load_config
from gimbalctl.errors import InputError
from gimbalctl.files import escape_line, unescape_line
from gimbalctl.targets import parse_json_target
from gimbalctl.telemetry import Recorder, read_recording
from gimbalctl.trajectory import Trajectory, parse_trajectory, read_trajectory

# per test, not a global profile; derandomized so CI sees the same examples every run
SETTINGS = settings(max_examples=120, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.large_base_example,
                                           HealthCheck.data_too_large])
FEW = settings(SETTINGS, max_examples=60)
CONFIGS = Path(__file__).resolve().parent.parent / "configs"
DEFAULT_TEXT = (CONFIGS / "yaw-pitch-roll.toml").read_text()
LONG = "x" * 10_000_000


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("props")


def _refused_or(fn: Callable[[], Any]) -> Any:
    """``fn()``'s result, or None when it raised an InputError with a short one-line message."""
    try:
        out = fn()
    except InputError as e:
        msg = str(e)
        assert len(msg) < 700, msg[:700]
        assert "\n" not in msg and "\r" not in msg, msg
        event(f"refused: {type(e).__name__}")
        return None
    event("parsed")
    return out


def _valid_trajectory(tr: Trajectory | None) -> None:
    if tr is None:
        return
    assert len(tr) >= 1
    assert np.isfinite(tr.times).all() and (np.diff(tr.times) > 0).all()
    assert np.allclose(np.linalg.norm(tr.quats, axis=1), 1.0)


# --------------------------------------------------------------------------- trajectories

FMTS = st.sampled_from(["csv", "tum", "json"])

HUGE = ["1" * 400, "1" * 5000, "1" * 400 + ".5", "-1e400", "1e-400", "nan", "inf", "Infinity", "NaN",
        "0x10", "1_0", "", " ", "١٢", "1e308", "-0"]
NUMBERISH = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-10 ** 30, max_value=10 ** 30).map(str),
    st.sampled_from(HUGE),
    st.text(max_size=8),
)
TUM_FIELD = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-10 ** 30, max_value=10 ** 30).map(str),
    st.sampled_from([h for h in HUGE if h.strip()]),
    st.text(st.characters(blacklist_categories=("Zs", "Zl", "Zp", "Cc", "Cs")), min_size=1, max_size=8),
)
CSV_HEADERS = st.sampled_from([
    "t,qw,qx,qy,qz", "t,qx,qy,qz,qw", "time,rx,ry,rz", "t,rx_deg,ry_deg,rz_deg", "t,yaw_deg,pitch_deg,roll_deg",
    "t,e1_rad,e2_rad,e3_rad", "t,yaw,pitch,roll", "t,qw,qx,qy", "t,t,qw,qx,qy,qz", "qw,qx,qy,qz",
])


def _unit(v: list[float]) -> list[float]:
    n = math.sqrt(sum(x * x for x in v))
    return [x / n for x in v]


UNIT = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(lambda v: sum(x * x for x in v) > 0.01).map(_unit)
STEPS = st.lists(st.floats(1e-3, 10), min_size=0, max_size=6)


@st.composite
def csv_texts(draw: st.DrawFn) -> str:
    """Mostly well-formed CSV (valid rows, now and then one field or line corrupted)."""
    lines = []
    if draw(st.booleans()):
        lines.append("# euler: " + draw(st.sampled_from(["ZYX", "zyx", "ZYZ", "XYZ", "ABC", "", "zYx"])))
    header = draw(CSV_HEADERS)
    lines.append(header)
    cols = header.split(",")
    t = draw(st.floats(-100, 100))
    for dt in draw(STEPS):
        t += dt
        q = draw(UNIT)
        fields = [repr(t)] + [repr(q["wxyz".index(c[1])]) if c in ("qw", "qx", "qy", "qz")
                              else repr(draw(st.floats(-400, 400))) for c in cols[1:]]
        if draw(st.integers(0, 3)) == 0:
            fields[draw(st.integers(0, len(fields) - 1))] = draw(NUMBERISH)
        if draw(st.integers(0, 9)) == 0:
            fields = fields[:-1] if draw(st.booleans()) else fields + ["0"]
        lines.append(",".join(fields))
        if draw(st.integers(0, 3)) == 0:
            lines.insert(draw(st.integers(0, len(lines))), draw(st.sampled_from(["", "# c", "# euler: ZYX"])))
    return "\n".join(lines) + draw(st.sampled_from(["", "\n", "\r\n"]))


@st.composite
def tum_texts(draw: st.DrawFn) -> str:
    """Mostly well-formed TUM (valid rows, now and then one field corrupted or missing)."""
    rows = []
    t = draw(st.floats(0, 1e6))
    for dt in draw(STEPS):
        t += dt
        w, x, y, z = draw(UNIT)
        fields = [repr(v) for v in (t, *draw(st.lists(st.floats(-1e3, 1e3), min_size=3, max_size=3)), x, y, z, w)]
        if draw(st.integers(0, 3)) == 0:
            fields[draw(st.integers(0, 7))] = draw(TUM_FIELD)
        if draw(st.integers(0, 9)) == 0:
            fields.pop()
        rows.append(" ".join(fields))
    return "\n".join(rows)


JSON_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(min_value=-10 ** 30, max_value=10 ** 30),
                         st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=6))
JSON_KEYS = st.one_of(st.sampled_from(["t", "q", "rotvec", "angles", "format", "version", "euler", "degrees",
                                       "keyframes", "description", "look_at", "seq"]), st.text(max_size=4))
JSONISH = st.recursive(JSON_SCALARS, lambda c: st.lists(c, max_size=5) | st.dictionaries(JSON_KEYS, c, max_size=5),
                       max_leaves=25)


@st.composite
def keyframe_docs(draw: st.DrawFn) -> Any:
    """Mostly well-formed JSON trajectories (now and then one value replaced by any JSON value)."""
    kind = draw(st.sampled_from(["q", "rotvec", "angles"]))
    value = {"q": UNIT, "rotvec": st.lists(st.floats(-10, 10), min_size=3, max_size=3),
             "angles": st.lists(st.floats(-400, 400), min_size=3, max_size=3)}[kind]
    frames: list[dict[str, Any]] = []
    t = draw(st.floats(-10, 10))
    for dt in draw(STEPS):
        t += dt
        frames.append({"t": t, kind: draw(value)})
        if draw(st.integers(0, 3)) == 0:
            if draw(st.booleans()):
                frames[-1]["t"] = draw(JSONISH)
            else:
                frames[-1][kind][0] = draw(JSONISH)
    if draw(st.integers(0, 4)) == 0:
        return frames
    doc: dict[str, Any] = {"keyframes": frames}
    for k, v in (("format", st.sampled_from(["gimbalctl-trajectory", "gimbalctl-trajectory", "x"])),
                 ("version", st.sampled_from([1, 1, 2])), ("euler", st.sampled_from(["ZYX", "xyz", "bad"])),
                 ("degrees", st.booleans() | JSON_SCALARS)):
        if draw(st.integers(0, 3)) > 0 or (k in ("euler", "degrees") and kind == "angles"):
            doc[k] = draw(v)
    return doc


@SETTINGS
@given(data=st.binary(max_size=600), fmt=FMTS)
@example(data=b"\xff\xfe" + "t,qw,qx,qy,qz\n".encode("utf-16-le"), fmt="csv")
@example(data=b"\x00" * 64, fmt="tum")
@example(data=b'[{"t": ' + b"1" * 5000 + b', "q": [1, 0, 0, 0]}]', fmt="json")
@example(data=b"t,qw,qx,qy,qz\n0,1,0,0,0\xff\n", fmt="csv")
def test_any_bytes_as_a_trajectory_file(scratch, data, fmt):
    p = scratch / f"t.{fmt}"
    p.write_bytes(data)
    _valid_trajectory(_refused_or(lambda: read_trajectory(p)))


@SETTINGS
@given(text=st.text(max_size=300), fmt=FMTS)
@example(text="[" * 100_000 + "]" * 100_000, fmt="json")
@example(text='{"keyframes": [{"t": 0, "q": [%s, 0, 0, 0]}]}' % ("1" * 400), fmt="json")
@example(text='[{"t": %s, "q": [1, 0, 0, 0]}]' % ("1" * 5000), fmt="json")
@example(text='[{"t": %s.5, "q": [1, 0, 0, 0]}]' % ("1" * 400), fmt="json")
@example(text="t,qw,qx,qy,qz\n0,1,0,0,0\n" + LONG + ",1,0,0,0\n", fmt="csv")
@example(text="0 0 0 0 0 0 0 " + LONG, fmt="tum")
@example(text="t,qw,qx,qy,qz\r0,1,0,0,0\r1,1,0,0,0\r", fmt="csv")
@example(text="t,qw,qx,qy,qz\n0," + "1" * 5000 + ",0,0,0\n", fmt="csv")
def test_any_text_as_a_trajectory(text, fmt):
    _valid_trajectory(_refused_or(lambda: parse_trajectory(text, fmt=fmt, name="f")))


@SETTINGS
@given(text=csv_texts(), degrees=st.sampled_from([None, True, False]),
       euler=st.sampled_from([None, "ZYX", "zyz"]))
@example(text="t,qw,qx,qy,qz\n0," + "1" * 5000 + ",0,0,0\n", degrees=None, euler=None)
@example(text="# euler: ZYX\nt,yaw_deg,pitch_deg,roll_deg\n0,0,0," + "9" * 400 + "\n", degrees=None, euler=None)
def test_csv_like_text(text, degrees, euler):
    _valid_trajectory(_refused_or(lambda: parse_trajectory(text, fmt="csv", euler=euler, degrees=degrees)))


@SETTINGS
@given(text=tum_texts())
@example(text="0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 " + "1" * 5000)
def test_tum_like_text(text):
    _valid_trajectory(_refused_or(lambda: parse_trajectory(text, fmt="tum")))


@SETTINGS
@given(doc=st.one_of(JSONISH, keyframe_docs()), degrees=st.sampled_from([None, True]))
@example(doc={"keyframes": [{"t": 0, "q": [1, 0, 0, 0]}], "format": ["x"] * 100}, degrees=None)
@example(doc=[{"t": 0, "q": [1, 0, 0, 0]}, {"t": 10 ** 400, "q": [1, 0, 0, 0]}], degrees=None)
@example(doc={"euler": "ZYX", "keyframes": [{"t": 0, "angles": [10 ** 4000, 0, 0]}]}, degrees=True)
def test_json_like_documents(doc, degrees):
    text = json.dumps(doc, allow_nan=True)
    _valid_trajectory(_refused_or(lambda: parse_trajectory(text, fmt="json", degrees=degrees)))


# --------------------------------------------------------------------------- configs

def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(v)


def _toml(doc: dict[str, Any]) -> str:
    """A small TOML writer for the shapes a config has (tables, one array of tables, values)."""
    out: list[str] = []
    for name, table in doc.items():
        if isinstance(table, list) and table and all(isinstance(t, dict) for t in table):
            for t in table:
                out.append(f"[[{json.dumps(name)}]]")
                out += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in t.items()]
        elif isinstance(table, dict):
            plain = {k: v for k, v in table.items() if not isinstance(v, dict)}
            out.append(f"[{json.dumps(name)}]")
            out += [f"{json.dumps(k)} = {_toml_value(v)}" for k, v in plain.items()]
            for k, v in table.items():
                if isinstance(v, dict):
                    out.append(f"[{json.dumps(name)}.{json.dumps(k)}]")
                    out += [f"{json.dumps(kk)} = {_toml_value(vv)}" for kk, vv in v.items()]
        else:
            out.insert(0, f"{json.dumps(name)} = {_toml_value(table)}")
    return "\n".join(out) + "\n"


def _default_doc() -> dict[str, Any]:
    import tomllib
    return tomllib.loads(DEFAULT_TEXT)


TOML_SCALARS = st.one_of(st.integers(-1000, 1000), st.floats(-1000, 1000),
                         st.booleans(), st.integers(min_value=-2 ** 70, max_value=2 ** 70),
                         st.floats(allow_nan=True, allow_infinity=True),
                         st.text(max_size=8), st.sampled_from(["yaw", "x", "y", "z", "XM430-W350", "park",
                                                               "position", "extended", "ypr\n1,2,3"]))
TOML_VALUES = st.recursive(TOML_SCALARS, lambda c: st.lists(c, max_size=4) | st.dictionaries(
    st.text(min_size=1, max_size=4), c, max_size=3), max_leaves=8)


@st.composite
def config_docs(draw: st.DrawFn) -> dict[str, Any]:
    doc = _default_doc()
    for _ in range(draw(st.integers(0, 2))):
        where = draw(st.sampled_from(["gimbal", "bus", "stop", "joints", "joints", "orientations", "top"]))
        value = draw(TOML_VALUES)
        t = doc.get(where)
        if where == "top":
            doc[draw(st.sampled_from(["gimbal", "extra", "joints"]))] = value
        elif where == "joints" and isinstance(t, list):
            j = t[draw(st.integers(0, len(t) - 1))]
            j[draw(st.sampled_from(sorted(j) + ["extra"]))] = value
        elif where == "orientations" and isinstance(t, dict):
            name = draw(st.sampled_from(["home", "park", "a\nb", "new"]))
            t[name] = draw(st.dictionaries(
                st.sampled_from(["quat", "euler", "deg", "joints_deg"]), TOML_VALUES, max_size=3))
        elif isinstance(t, dict):
            t[draw(st.sampled_from(sorted(t) + ["extra"]))] = value
    return doc


@FEW
@given(data=st.binary(max_size=400))
@example(data=DEFAULT_TEXT.encode("utf-16"))
@example(data=b"\x7fELF\x02\x01\x01\x00" + bytes(range(256)))
@example(data=DEFAULT_TEXT.encode() + b"\nx = " + b"[" * 100_000 + b"]" * 100_000)
@example(data=DEFAULT_TEXT.replace("max_deg = 135", "max_deg = " + "1" * 5000).encode())
@example(data=DEFAULT_TEXT.replace("max_deg = 135", "max_deg = " + "1" * 400).encode())
@example(data=DEFAULT_TEXT.replace('name = "yaw-pitch-roll"', 'name = "ypr\\n1,2,3"').encode())
@example(data=DEFAULT_TEXT.replace("rate_hz = 200", "rate_hz = " + "9" * 400 + ".0").encode())
def test_any_bytes_as_a_config(scratch, data):
    p = scratch / "c.toml"
    p.write_bytes(data)
    _refused_or(lambda: load_config(p))


@FEW
@given(doc=config_docs())
@example(doc={**_default_doc(), "bus": {"rate_hz": 10 ** 400}})
@example(doc={**_default_doc(), "gimbal": {"name": "ypr\n1,2,3"}})
@example(doc={**_default_doc(), "orientations": {"a\u2028b": {"joints_deg": [0, 0, 0]}}})
def test_config_like_documents(scratch, doc):
    p = scratch / "d.toml"
    p.write_text(_toml(doc), encoding="utf-8")
    cfg = _refused_or(lambda: load_config(p))
    if cfg is not None:
        assert all(c.isprintable() for c in cfg.name)
        assert all(n.isidentifier() for n in cfg.joint_names)


# --------------------------------------------------------------------------- live lines

TARGETS = st.fixed_dictionaries({}, optional={
    "q": UNIT | st.lists(st.one_of(st.floats(-2, 2), JSON_SCALARS), max_size=5),
    "euler": st.lists(st.floats(-400, 400), min_size=3, max_size=3) | st.lists(JSON_SCALARS, max_size=4),
    "look_at": st.lists(st.floats(), min_size=3, max_size=3) | st.lists(JSON_SCALARS, max_size=4),
    "seq": st.one_of(st.sampled_from(["ZYX", "zyx", "XYX", "ABC"]), JSON_SCALARS),
    "degrees": st.one_of(st.booleans(), JSON_SCALARS),
})


def _valid_quat(q: Any) -> None:
    if q is not None:
        assert len(q) == 4 and all(math.isfinite(x) for x in q)
        assert abs(math.sqrt(sum(x * x for x in q)) - 1.0) < 1e-9


@SETTINGS
@given(line=st.text(max_size=200))
@example(line='{"q": [%s, 0, 0, 0]}' % ("1" * 400))
@example(line='{"q": [%s, 0, 0, 0]}' % ("1" * 5000))
@example(line='{"look_at": [%s, 0, 0]}' % ("1" * 4000))
@example(line="[" * 1000 + "]" * 1000)
@example(line='{"q": ' + "[" * 1000 + "]" * 1000 + "}")
@example(line='{"q": "' + LONG + '"}')
@example(line='{"look_at": [1e308, 1e308, 1e308]}')
@example(line='{"look_at": [5e-324, 0, 0]}')
@example(line='{"euler": [1e308, 0, 0], "seq": "ZYX", "degrees": true}')
def test_any_text_as_a_live_line(line):
    _valid_quat(_refused_or(lambda: parse_json_target(line)))


@SETTINGS
@given(obj=st.one_of(TARGETS, JSONISH), current=st.none() | st.just((0.0, 0.0, 0.0, 1.0)))
@example(obj={"q": [10 ** 400, 0, 0, 0]}, current=None)
@example(obj={"euler": [0, 10 ** 1000, 0], "seq": "ZYX"}, current=None)
@example(obj={"look_at": [1e300, 1e300, 0]}, current=None)
def test_target_like_live_lines(obj, current):
    _valid_quat(_refused_or(lambda: parse_json_target(json.dumps(obj, allow_nan=True), current)))


# --------------------------------------------------------------------------- recordings

@FEW
@given(meta=st.dictionaries(st.text(max_size=10), st.text(max_size=20), max_size=3), fault=st.text(max_size=30),
       note=st.text(max_size=20))
@example(meta={"config": "ypr\n1,2,3"}, fault="a\nb", note="x\ry")
def test_recordings_round_trip_any_text(scratch, meta, fault, note):
    p = scratch / "r.csv"
    with Recorder(p, ["yaw", "pitch", "roll"], meta=meta) as rec:
        rec.record(0.0, (1, 0, 0, 0), (0, 0, 0), (0, 0, 0), (0, 0, 0), 0.0, 1e-4, False, fault=fault)
        rec.note(note)
    r = read_recording(p)
    assert len(r) == 1
    assert r.faults == ([fault] if fault else [])
    expected: dict[str, str] = {}          # the reader's model: '# key: value', stripped, unescaped
    lines = [escape_line(str(k)).replace(":", "\\x3a") + ": " + escape_line(v) for k, v in meta.items()]
    for line in lines + ["units: …", escape_line(note)]:
        k, sep, v = line.strip().partition(":")
        if sep:
            expected[unescape_line(k.strip())] = unescape_line(v.strip())
    expected.pop("units")
    assert {k: r.meta[k] for k in expected} == expected
