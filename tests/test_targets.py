"""Targets from the CLI and JSON lines: every form, and refusals that say what is wrong."""
import math

import numpy as np
import pytest

from gimbalctl import so3
from gimbalctl.errors import InputError
from gimbalctl.targets import look_at, parse_euler, parse_json_target, parse_quat


def test_quat_normalised_and_sign_fixed():
    q = parse_quat("-1.0005,0,0,0")
    assert q == pytest.approx((1.0, 0.0, 0.0, 0.0))


@pytest.mark.parametrize("text,msg", [("1,0,0", "4 comma-separated"), ("1,0,0,x", "numbers"),
                                      ("2,0,0,0", "norm"), ("nan,0,0,0", "finite")])
def test_quat_refused(text, msg):
    with pytest.raises(InputError, match=msg):
        parse_quat(text)


def test_euler_degrees_matches_so3():
    q = parse_euler("ZYX:30,60,-10", degrees=True)
    R = so3.euler_to_matrix(np.radians([30, 60, -10]), "ZYX")
    assert so3.geodesic_distance(so3.quat_to_matrix(q), R) < 1e-12


@pytest.mark.parametrize("text,msg", [("ZYX", "SEQ:A,B,C"), ("ZZX:1,2,3", "unknown Euler sequence"),
                                      ("ZYX:1,2", "3 comma-separated")])
def test_euler_refused(text, msg):
    with pytest.raises(InputError, match=msg):
        parse_euler(text)


@pytest.mark.parametrize("d", [(1, 0, 0), (0, 1, 0), (1, 1, -1), (-3, 0.2, 0.5), (0, 0, -1), (0, 0, 1)])
def test_look_at_points_x_axis_and_keeps_y_horizontal(d):
    q = look_at(d)
    R = so3.quat_to_matrix(q)
    x = np.array(d, float) / np.linalg.norm(d)
    np.testing.assert_allclose(R[:, 0], x, atol=1e-12)
    if abs(x[2]) < 0.999:
        assert abs(R[2, 1]) < 1e-12          # no roll: y axis horizontal
        assert R[2, 2] > 0                   # z axis up-ish
    assert so3.is_rotation(R)


def test_look_at_straight_down_keeps_heading():
    current = so3.euler_to_quat([math.radians(40), 0, 0], "ZYX")
    q = look_at((0, 0, -1), tuple(current))
    R = so3.quat_to_matrix(q)
    Rc = so3.quat_to_matrix(current)
    np.testing.assert_allclose(R[:, 1], Rc[:, 1], atol=1e-12)   # y axis (heading) unchanged


def test_json_forms_agree():
    e = parse_json_target('{"euler": [30, 45, 0], "seq": "ZYX", "degrees": true}')
    q = parse_json_target('{"q": [%r, %r, %r, %r]}' % tuple(e))
    assert so3.quat_distance(e, q) < 1e-12
    la = parse_json_target('{"look_at": [1, 0, 0]}')
    assert so3.quat_distance(la, (1, 0, 0, 0)) < 1e-12


@pytest.mark.parametrize("line,msg", [
    ("{bad json", "not valid JSON"),
    ("[1, 2]", "JSON object"),
    ('{"q": [1, 0, 0]}', "4 finite numbers"),
    ('{"q": [1, 0, 0, 0], "look_at": [1, 0, 0]}', "exactly one"),
    ('{"euler": [1, 2, 3]}', "needs \\\"seq\\\""),
    ('{"euler": [1, 2, 3], "seq": "QQQ"}', "unknown Euler sequence"),
    ('{"q": [3, 0, 0, 0]}', "norm"),
    ('{"look_at": [0, 0, 0]}', "zero"),
    ('{"q": [1, 0, 0, true]}', "finite numbers"),
])
def test_json_refused(line, msg):
    with pytest.raises(InputError, match=msg):
        parse_json_target(line)
