"""Mission exports: .plan / QGC WPL 110 / DJI WPML round-trip and pass strict checks; the CLI."""

from __future__ import annotations

import io
import json
import math
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from lxml import etree

from ludo_bridge.exports import (
    KML_NS,
    WPML_NS,
    check_wpml,
    export_bytes,
    read_export,
    template_kml,
)
from ludo_bridge.mission import MissionError
from ludo_bridge.waypoint import WaypointPlanner
from ludo_msgs_py.actions import to_flat
from ludo_sim.geodesy import GeoOrigin, geodetic_to_enu
from ludo_sim.grid import PAPER_GRID

ORIGIN = GeoOrigin(28.2311, 113.0045, 52.5)
CELLS = [(5, 5, 0), (5, 7, 0), (5, 7, 1), (8, 7, 1)]
ACTIONS = [to_flat('north', 2), to_flat('up', 1), to_flat('east', 3), to_flat('stop', 1)]


def _waypoints():
    planner = WaypointPlanner(ORIGIN, speed_m_s=8.0, hover_s=2.0)
    return planner, [planner.waypoint_of_cell(c) for c in CELLS]


def _same(a, b, tol_deg=1e-9, tol_m=1e-3):
    assert len(a) == len(b)
    for u, v in zip(a, b):
        assert abs(u.latitude - v.latitude) < tol_deg and abs(u.longitude - v.longitude) < tol_deg
        assert abs(u.altitude_rel_m - v.altitude_rel_m) < tol_m
        assert abs((u.heading_deg - v.heading_deg + 180) % 360 - 180) < 1e-2
        assert abs(u.gimbal_pitch_deg - v.gimbal_pitch_deg) < 1e-2
        assert (u.speed_m_s, u.hover_s, u.take_photo) == pytest.approx(
            (v.speed_m_s, v.hover_s, v.take_photo)
        )


@pytest.mark.parametrize('fmt', ['plan', 'wpl', 'wpml'])
def test_export_round_trips_through_our_reader(fmt: str) -> None:
    planner, wps = _waypoints()
    data = export_bytes(fmt, wps, planner.home, 160.0)
    back = read_export(fmt, data)
    _same(back.waypoints, wps, tol_deg=2e-9 if fmt == 'wpml' else 1e-12)
    assert back.home == pytest.approx(planner.home)


def test_plan_is_strict_qgc_json() -> None:
    planner, wps = _waypoints()
    text = export_bytes('plan', wps, planner.home).decode()
    assert 'NaN' not in text and 'Infinity' not in text
    doc = json.loads(text)
    assert (
        doc['fileType'] == 'Plan'
        and doc['version'] == 1
        and doc['groundStation'] == 'QGroundControl'
    )
    assert set(doc) == {
        'fileType',
        'geoFence',
        'groundStation',
        'mission',
        'rallyPoints',
        'version',
    }
    m = doc['mission']
    assert (
        m['version'] == 2
        and m['plannedHomePosition'] == list(planner.home)
        and m['firmwareType'] == 3
    )
    for n, item in enumerate(m['items'], start=1):
        assert item['type'] == 'SimpleItem' and item['doJumpId'] == n and len(item['params']) == 7
        assert isinstance(item['autoContinue'], bool) and isinstance(item['command'], int)
        assert all(p is None or isinstance(p, (int, float)) for p in item['params'])
    assert m['items'][0]['command'] == 22 and m['items'][-1]['command'] == 20  # take-off ... RTL


def test_wpl_columns_and_coordinates_agree_with_the_geodesy() -> None:
    planner, wps = _waypoints()
    text = export_bytes('wpl', wps, planner.home).decode()
    lines = text.split('\r\n')
    assert lines[0] == 'QGC WPL 110' and lines[-1] == ''
    rows = [line.split('\t') for line in lines[1:-1]]
    assert all(len(r) == 12 for r in rows)
    assert [int(r[0]) for r in rows] == list(range(len(rows)))
    assert rows[0][1] == '1' and all(r[1] == '0' for r in rows[1:])  # home is the current line 0
    assert (float(rows[0][8]), float(rows[0][9]), float(rows[0][10])) == planner.home
    nav = [r for r in rows[1:] if r[3] == '16']
    assert len(nav) == len(CELLS)
    for r, cell in zip(nav, CELLS):
        assert r[2] == '3'  # MAV_FRAME_GLOBAL_RELATIVE_ALT
        x, y, z = geodetic_to_enu(float(r[8]), float(r[9]), ORIGIN.alt + float(r[10]), ORIGIN)
        assert math.dist((x, y, z), PAPER_GRID.position(cell)) < 0.1


def test_wpml_kmz_xml_validates() -> None:
    planner, wps = _waypoints()
    data = export_bytes('wpml', wps, planner.home, 160.0)
    kmz = zipfile.ZipFile(io.BytesIO(data))
    assert sorted(kmz.namelist()) == ['wpmz/template.kml', 'wpmz/waylines.wpml']
    ns = {'k': KML_NS, 'w': WPML_NS}
    for name in ('template.kml', 'waylines.wpml'):
        raw = kmz.read(f'wpmz/{name}')
        root = etree.fromstring(raw)  # well-formed XML with the declared encoding
        assert raw.startswith(b'<?xml version="1.0" encoding="UTF-8"?>')
        check_wpml(name, raw)
        assert (
            root.findtext('k:Document/w:missionConfig/w:droneInfo/w:droneEnumValue', namespaces=ns)
            == '77'
        )
        pms = root.findall('k:Document/k:Folder/k:Placemark', ns)
        assert len(pms) == len(CELLS)
        funcs = [a.text for a in pms[0].findall('w:actionGroup/w:action/w:actionActuatorFunc', ns)]
        assert funcs == ['gimbalRotate', 'hover', 'takePhoto']
    way = etree.fromstring(kmz.read('wpmz/waylines.wpml'))
    assert (
        way.findtext('k:Document/k:Folder/w:executeHeightMode', namespaces=ns)
        == 'relativeToStartPoint'
    )
    assert float(way.findtext('k:Document/k:Folder/w:distance', namespaces=ns)) == 160.0


def test_wpml_text_is_escaped_by_the_xml_builder() -> None:
    # template.kml and waylines.wpml are built with lxml.etree (no XML written by hand): text
    # that is markup elsewhere comes back as the same text, and the document still checks
    planner, wps = _waypoints()
    author = 'a&b <c> "d"'
    raw = template_kml(wps, planner.home, author=author, now_ms=7).encode()
    root = check_wpml('template.kml', raw)
    ns = {'k': KML_NS, 'w': WPML_NS}
    assert root.findtext('k:Document/w:author', namespaces=ns) == author
    assert root.findtext('k:Document/w:createTime', namespaces=ns) == '7'
    assert raw.startswith(b'<?xml version="1.0" encoding="UTF-8"?>\n<kml ')


@pytest.mark.parametrize(
    'bad,match',
    [
        (b'<kml xmlns="http://www.opengis.net/kml/2.2"><Document>', 'not well-formed'),
        (
            b'<kml xmlns="http://www.opengis.net/kml/2.2" xmlns:wpml="http://www.dji.com/wpmz/1.0.2"><Document>'
            b'<wpml:missionConfig><wpml:flyToWaylineMode>fast</wpml:flyToWaylineMode></wpml:missionConfig>'
            b'</Document></kml>',
            'flyToWaylineMode value',
        ),
        (
            b'<kml xmlns="http://www.opengis.net/kml/2.2" xmlns:wpml="http://www.dji.com/wpmz/1.0.2"><Document>'
            b'<wpml:madeUp>1</wpml:madeUp></Document></kml>',
            'not a published',
        ),
    ],
)
def test_wpml_check_refuses_bad_xml(bad: bytes, match: str) -> None:
    with pytest.raises(MissionError, match=match):
        check_wpml('waylines.wpml', bad)


def _run_json(tmp_path: Path) -> Path:
    rows = [
        {
            'episode': 0,
            'env': '3-2-4/1',
            'env_index': 0,
            'start_view': 0,
            'start_cell': [0, 0, 0],
            'final_view': 0,
            'final_cell': [0, 0, 0],
            'actions': [to_flat('stop', 1)],
            'recognised': False,
        },
        {
            'episode': 1,
            'env': '3-2-4/1',
            'env_index': 0,
            'start_view': PAPER_GRID.view_index(CELLS[0]),
            'start_cell': list(CELLS[0]),
            'final_view': PAPER_GRID.view_index(CELLS[-1]),
            'final_cell': list(CELLS[-1]),
            'actions': ACTIONS,
            'recognised': True,
        },
    ]
    path = tmp_path / 'run.json'
    path.write_text(json.dumps({'test': {'episodes': 2, 'records': rows}}))
    origin_dir = tmp_path / 'data' / '3' / '3-2'
    origin_dir.mkdir(parents=True)
    (origin_dir / 'origin.json').write_text(json.dumps(ORIGIN.to_dict()))
    return path


def _ludo(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(Path(sys.executable).with_name('ludo')), *args],
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_ludo_mission_export_cli(tmp_path: Path) -> None:
    run = _run_json(tmp_path)
    for fmt, suffix in (('plan', '.plan'), ('wpl', '.waypoints'), ('wpml', '.kmz')):
        out = tmp_path / f'ep1{suffix}'
        proc = _ludo(
            'mission',
            'export',
            '--episode',
            f'{run}:1',
            '--data',
            str(tmp_path / 'data'),
            '--format',
            fmt,
            '--out',
            str(out),
        )
        assert proc.returncode == 0, proc.stderr
        assert '4 waypoints' in proc.stdout and 'env 3-2-4/1' in proc.stdout
        back = read_export(fmt, out.read_bytes())
        planner = WaypointPlanner(ORIGIN)
        assert [
            math.dist(planner.enu(w), PAPER_GRID.position(c)) < 0.1
            for w, c in zip(back.waypoints, CELLS)
        ] == [True] * 4
    bad = _ludo(
        'mission',
        'export',
        '--episode',
        f'{run}:7',
        '--origin',
        '28,113',
        '--format',
        'plan',
        '--out',
        str(tmp_path / 'x.plan'),
    )
    assert bad.returncode == 2 and 'no episode 7' in bad.stderr
    no_origin = _ludo(
        'mission',
        'export',
        '--episode',
        f'{run}:1',
        '--format',
        'plan',
        '--out',
        str(tmp_path / 'y'),
    )
    assert no_origin.returncode == 2 and '--origin' in no_origin.stderr


def _decisions(start, actions, episode_stamp):
    from ludo_msgs_py.actions import displacement, from_flat
    from ludo_msgs_py.records import PolicyDecision

    out, cell = [], tuple(start)
    for step, flat in enumerate(actions):
        kind, rng = from_flat(flat)
        name = kind.name.lower()
        target = tuple(c + d for c, d in zip(cell, displacement(kind, rng)))
        out.append(
            PolicyDecision(
                episode_stamp + step,
                'oracle',
                step,
                'stop' if name == 'stop' else 'move',
                name,
                rng,
                4,
                cell,
                target,
                (),
                (),
            )
        )
        cell = target
    return out


def test_export_from_a_recorded_mcap(tmp_path: Path) -> None:
    from ludo_bridge.recorder import McapRecorder
    from ludo_msgs_py.codecs import record_to_msg
    from ludo_msgs_py.records import EpisodeResult
    from ludo_msgs_py.topics import EPISODE_RESULT, POLICY_DECISION

    run = _run_json(tmp_path)  # also writes the dataset's origin.json
    bag = tmp_path / 'run.mcap'
    rec = McapRecorder(bag, flush_period_s=0)
    for row in (EPISODE_RESULT, POLICY_DECISION):
        rec.add_topic(row.name, row.msg_type)
    t = 1_000_000_000
    episodes = [((2, 2, 0), [to_flat('stop', 1)]), (CELLS[0], ACTIONS)]
    for n, (start, acts) in enumerate(episodes):
        decisions = _decisions(start, acts, (n + 1) * 10_000)
        for d in decisions:
            t += 1000
            rec.write_message(POLICY_DECISION.name, record_to_msg(d), log_time_ns=t)
        final = decisions[-1].current_cell
        result = EpisodeResult(
            (n + 1) * 10_000 + 99,
            '3-2-4',
            1,
            n,
            'oracle',
            len(acts),
            0 if n == 0 else 6,
            0.4,
            True,
            'focus',
            'focus',
            start,
            final,
            False,
        )
        t += 1000
        rec.write_message(EPISODE_RESULT.name, record_to_msg(result), log_time_ns=t)
    rec.close()
    out = tmp_path / 'from_bag.waypoints'
    proc = _ludo(
        'mission',
        'export',
        '--episode',
        f'{bag}:1',
        '--data',
        str(tmp_path / 'data'),
        '--format',
        'wpl',
        '--out',
        str(out),
    )
    assert proc.returncode == 0, proc.stderr
    from_bag = read_export('wpl', out.read_bytes())
    out_json = tmp_path / 'from_json.waypoints'
    assert (
        _ludo(
            'mission',
            'export',
            '--episode',
            f'{run}:1',
            '--data',
            str(tmp_path / 'data'),
            '--format',
            'wpl',
            '--out',
            str(out_json),
        ).returncode
        == 0
    )
    # same path either way
    assert from_bag.waypoints == read_export('wpl', out_json.read_bytes()).waypoints
    missing = _ludo(
        'mission',
        'export',
        '--episode',
        f'{bag}:5',
        '--origin',
        '28,113',
        '--format',
        'wpl',
        '--out',
        str(tmp_path / 'z'),
    )
    assert missing.returncode == 2 and 'no episode 5' in missing.stderr


def test_mission_export_into_a_folder_that_cannot_be_written_is_one_line(tmp_path: Path) -> None:
    run = _run_json(tmp_path)
    (tmp_path / 'a-file').write_text('mine')
    for out, why in (
        ('/proc/ludo-no-such-dir/ep1.plan', 'cannot write'),  # refused by the kernel, even root
        (str(tmp_path / 'a-file' / 'ep1.plan'), 'is not a directory'),  # seen while parsing
    ):
        res = _ludo('mission', 'export', '--episode', f'{run}:1', '--origin', '28,113',
                    '--format', 'plan', '--out', out)  # fmt: skip
        lines = [ln for ln in res.stderr.splitlines() if ln.startswith('ludo')]  # + usage
        assert res.returncode == 2 and 'Traceback' not in res.stderr, res.stderr
        assert len(lines) == 1 and out in lines[0] and why in lines[0], res.stderr
    assert (tmp_path / 'a-file').read_text() == 'mine'
