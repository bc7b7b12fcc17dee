"""scripts/compare_bags.py, the "behaviour unchanged" proof: equal bags are identical, a changed
value differs, payloads that differ only in CDR padding bytes are the same decoded, bad input exits 2."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip('regolith_bringup.bag')
from regolith_bringup.bag import BagWriter  # noqa: E402
from regolith_bringup.bag import qos as bag_qos  # noqa: E402

SCRIPT = Path(__file__).resolve().parents[1] / 'scripts/compare_bags.py'


def _payloads(positions) -> list[bytearray]:
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    out = []
    for i, p in enumerate(positions):
        msg = JointState(name=['j1'], position=[p])
        msg.header.frame_id = 'ab'  # 4 CDR header + 8 stamp + 4 length + 'ab\0': one padding byte at 19
        msg.header.stamp.sec = i
        out.append(bytearray(serialize_message(msg)))
    return out


def _bag(path: Path, payloads) -> Path:
    with BagWriter(str(path)) as writer:
        writer.add_topic('/joint_states', 'sensor_msgs/msg/JointState', offered_qos_profiles=[bag_qos.make_profile()])
        for i, data in enumerate(payloads):
            writer.write('/joint_states', bytes(data), 1_000_000_000 + i * 4_000_000)
    return path


def _compare(a: Path, b: Path):
    done = subprocess.run([sys.executable, str(SCRIPT), str(a), str(b)], capture_output=True, text=True, timeout=120)
    return done.returncode, done.stdout + done.stderr


def test_compare_bags_tells_equal_changed_and_padding_only_bags_apart(tmp_path):
    base = _payloads([0.1, 0.2, 0.3])
    a = _bag(tmp_path / 'a', base)
    assert _compare(a, _bag(tmp_path / 'same', _payloads([0.1, 0.2, 0.3])))[0] == 0

    rc, out = _compare(a, _bag(tmp_path / 'changed', _payloads([0.1, 0.2, 0.30001])))
    assert rc == 1 and '/joint_states: 3 / 3 messages, DIFFERS' in out, out

    padded = _payloads([0.1, 0.2, 0.3])
    padded[1][19] = base[1][19] ^ 0xFF  # a padding byte: Fast CDR leaves whatever was in memory there
    rc, out = _compare(a, _bag(tmp_path / 'padded', padded))
    assert rc == 0 and 'same decoded (bytes differ: padding)' in out and 'identical' in out, out

    nan, nan_padded = _payloads([float('nan')]), _payloads([float('nan')])
    nan_padded[0][19] = nan[0][19] ^ 0xFF
    rc, out = _compare(_bag(tmp_path / 'nan', nan), _bag(tmp_path / 'nan_padded', nan_padded))
    assert rc == 0, out  # NaN equals NaN when decoded (a held joint's reading may be NaN)

    rc, out = _compare(a, _bag(tmp_path / 'shorter', base[:2]))
    assert rc == 1 and '3 / 2 messages, DIFFERS' in out, out

    (tmp_path / 'broken').mkdir()
    (tmp_path / 'broken' / 'x.mcap').write_bytes(b'not an mcap file')
    rc, out = _compare(a, tmp_path / 'broken')
    assert rc == 2 and 'compare_bags:' in out, out
