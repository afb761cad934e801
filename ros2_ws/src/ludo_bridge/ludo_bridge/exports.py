"""Mission files of one episode's path: QGroundControl ``.plan``, ``QGC WPL 110`` and DJI WPML.

- ``.plan``: the JSON QGroundControl writes (``fileType: Plan``, ``mission.items`` of
  ``SimpleItem``, ``plannedHomePosition``), see docs.qgroundcontrol.com "Plan File Format".
  NaN parameters are written as ``null``, as QGroundControl does.
- ``QGC WPL 110``: tab-separated ``INDEX CURRENT FRAME COMMAND P1..P4 X Y Z AUTOCONTINUE``,
  line 0 = home (mavlink.io "File Formats").
- WPML: a ``.kmz`` (zip) holding ``wpmz/template.kml`` and ``wpmz/waylines.wpml`` as DJI Pilot 2
  loads them for Mavic 3 Enterprise waypoint missions (DJI Cloud API, "DJI WPML": drone enum
  77 = M3E series, payload enum 66 = M3E camera; heights relative to the take-off point).

Every writer has a reader here, so an export round-trips through the project's own code, and
``check_wpml`` is the strict structural check of the XML (namespaces, required elements in
order, value types) the tests run on every written file.
"""

from __future__ import annotations

import io
import json
import math
import time
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ludo_bridge.mission import (
    CMD_NAV_WAYPOINT,
    FRAME_GLOBAL_RELATIVE_ALT,
    Mission,
    MissionError,
    MissionItem,
    build_mission,
    waypoints_from_items,
)
from ludo_bridge.waypoint import Waypoint

FORMATS = ('plan', 'wpl', 'wpml')
SUFFIX = {'plan': '.plan', 'wpl': '.waypoints', 'wpml': '.kmz'}
KML_NS = 'http://www.opengis.net/kml/2.2'
WPML_NS = 'http://www.dji.com/wpmz/1.0.2'
WPL_HEADER = 'QGC WPL 110'
M3E_DRONE_ENUM, M3E_DRONE_SUB_ENUM, M3E_PAYLOAD_ENUM = 77, 0, 66
FIRMWARE_ARDUPILOT, VEHICLE_QUADROTOR = 3, 2


@dataclass(frozen=True)
class ExportedMission:
    """What a reader gets back from a mission file."""

    home: tuple[float, float, float]  # lat, lon, alt (AMSL for plan/wpl; WPML: take-off ref point)
    waypoints: list[Waypoint]
    items: list[MissionItem] | None  # plan / wpl only


# --- QGroundControl .plan -------------------------------------------------------------------
def _json_number(v: float) -> float | int | None:
    if math.isnan(v):
        return None
    return int(v) if float(v).is_integer() and abs(v) < 2**53 else float(v)


def plan_json(
    mission: Mission, home: tuple[float, float, float], cruise_speed: float
) -> dict[str, Any]:
    items = []
    for item in mission.items[1:]:
        entry: dict[str, Any] = {
            'autoContinue': bool(item.autocontinue),
            'command': item.command,
            'doJumpId': item.seq,
            'frame': item.frame,
            'params': [_json_number(p) for p in item.params],
            'type': 'SimpleItem',
        }
        if item.frame == FRAME_GLOBAL_RELATIVE_ALT:
            entry.update(
                {'AMSLAltAboveTerrain': None, 'Altitude': _json_number(item.z), 'AltitudeMode': 1}
            )
        items.append(entry)
    return {
        'fileType': 'Plan',
        'geoFence': {'circles': [], 'polygons': [], 'version': 2},
        'groundStation': 'QGroundControl',
        'mission': {
            'cruiseSpeed': cruise_speed,
            'firmwareType': FIRMWARE_ARDUPILOT,
            'globalPlanAltitudeMode': 1,
            'hoverSpeed': 5,
            'items': items,
            'plannedHomePosition': list(home),
            'vehicleType': VEHICLE_QUADROTOR,
            'version': 2,
        },
        'rallyPoints': {'points': [], 'version': 2},
        'version': 1,
    }


def read_plan(data: str | bytes) -> ExportedMission:
    """Strict reader of the .plan subset we write (SimpleItems only)."""
    try:
        doc = json.loads(data)
    except json.JSONDecodeError as exc:
        raise MissionError(f'.plan: not valid JSON ({exc})') from None
    for key, want in (('fileType', 'Plan'), ('version', 1)):
        if doc.get(key) != want:
            raise MissionError(f'.plan: {key} is {doc.get(key)!r}, expected {want!r}')
    mission = doc.get('mission')
    if not isinstance(mission, dict) or mission.get('version') != 2:
        raise MissionError('.plan: mission object missing or not version 2')
    home = mission.get('plannedHomePosition')
    if not (isinstance(home, list) and len(home) == 3):
        raise MissionError(f'.plan: plannedHomePosition {home!r} is not [lat, lon, alt]')
    items = [
        MissionItem(0, 0, CMD_NAV_WAYPOINT, x=float(home[0]), y=float(home[1]), z=float(home[2]))
    ]
    for n, entry in enumerate(mission.get('items') or [], start=1):
        if entry.get('type') != 'SimpleItem':
            raise MissionError(
                f'.plan: mission.items[{n - 1}].type {entry.get("type")!r} is not SimpleItem'
            )
        params = entry['params']
        if len(params) != 7:
            raise MissionError(
                f'.plan: mission.items[{n - 1}].params has {len(params)} values, expected 7'
            )
        p = [math.nan if v is None else float(v) for v in params]
        if entry['doJumpId'] != n:
            raise MissionError(
                f'.plan: mission.items[{n - 1}].doJumpId {entry["doJumpId"]} is not {n}'
            )
        items.append(
            MissionItem(
                n,
                int(entry['frame']),
                int(entry['command']),
                *p,
                autocontinue=int(bool(entry['autoContinue'])),
            )
        )
    return ExportedMission(tuple(map(float, home)), waypoints_from_items(items), items)


# --- QGC WPL 110 ----------------------------------------------------------------------------
def _wpl_number(v: float) -> str:
    return 'nan' if math.isnan(v) else repr(float(v))


def wpl_text(mission: Mission) -> str:
    lines = [WPL_HEADER]
    for item in mission.items:
        current = 1 if item.seq == 0 else 0
        fields = [
            str(item.seq),
            str(current),
            str(item.frame),
            str(item.command),
            *(_wpl_number(p) for p in item.params),
            str(item.autocontinue),
        ]
        lines.append('\t'.join(fields))
    return '\r\n'.join(lines) + '\r\n'


def read_wpl(text: str) -> ExportedMission:
    lines = [line for line in text.splitlines() if line.strip()]
    if not lines or lines[0].strip() != WPL_HEADER:
        raise MissionError(f'WPL: first line {lines[0] if lines else ""!r} is not {WPL_HEADER!r}')
    items = []
    for n, line in enumerate(lines[1:]):
        cols = line.split('\t')
        if len(cols) != 12:
            raise MissionError(f'WPL line {n + 2}: {len(cols)} tab-separated columns, expected 12')
        try:
            seq, current, frame, command = (int(c) for c in cols[:4])
            params = [float(c) for c in cols[4:11]]
            auto = int(cols[11])
        except ValueError as exc:
            raise MissionError(f'WPL line {n + 2}: {exc}') from None
        if seq != n:
            raise MissionError(f'WPL line {n + 2}: index {seq}, expected {n}')
        items.append(MissionItem(seq, frame, command, *params, current=current, autocontinue=auto))
    if not items:
        raise MissionError('WPL: no home line')
    home = (items[0].x, items[0].y, items[0].z)
    return ExportedMission(home, waypoints_from_items(items), items)


# --- DJI WPML (.kmz) ------------------------------------------------------------------------
def _f(v: float, digits: int = 6) -> str:
    """A decimal without trailing zeros ('12.5', '120', '-45.123')."""
    text = f'{v:.{digits}f}'
    if '.' in text:
        text = text.rstrip('0').rstrip('.')
    return '0' if text in ('-0', '') else text


def _wpml(parent: Any, name: str, text: object = None) -> Any:
    """A ``wpml:NAME`` child of ``parent`` (with ``text`` when given)."""
    from lxml import etree

    el = etree.SubElement(parent, f'{{{WPML_NS}}}{name}')
    if text is not None:
        el.text = str(text)
    return el


def _wpml_all(parent: Any, fields: Sequence[tuple[str, object]]) -> Any:
    """``wpml:`` children of ``parent`` in order, one per (name, text); returns ``parent``."""
    for name, text in fields:
        _wpml(parent, name, text)
    return parent


def _mission_config(parent: Any, home: tuple[float, float, float], speed: float, template: bool):
    lat, lon, alt = home
    config = _wpml_all(
        _wpml(parent, 'missionConfig'),
        [
            ('flyToWaylineMode', 'safely'),
            ('finishAction', 'goHome'),
            ('exitOnRCLost', 'executeLostAction'),
            ('executeRCLostAction', 'goBack'),
            ('takeOffSecurityHeight', 20),
        ],
    )
    if template:
        _wpml(config, 'takeOffRefPoint', f'{lat:.9f},{lon:.9f},{_f(alt, 3)}')
        _wpml(config, 'takeOffRefPointAGLHeight', 0)
    _wpml(config, 'globalTransitionalSpeed', _f(speed, 2))
    drone = _wpml(config, 'droneInfo')
    _wpml_all(
        drone, [('droneEnumValue', M3E_DRONE_ENUM), ('droneSubEnumValue', M3E_DRONE_SUB_ENUM)]
    )
    payload = _wpml(config, 'payloadInfo')
    _wpml_all(payload, [('payloadEnumValue', M3E_PAYLOAD_ENUM), ('payloadPositionIndex', 0)])


def _actions(parent: Any, index: int, wp: Waypoint) -> None:
    """Action group on reaching a waypoint: gimbal
    pitch, hover, photo (WPML actionActuatorFunc)."""
    acts: list[tuple[str, list[tuple[str, object]]]] = [
        (
            'gimbalRotate',
            [
                ('gimbalHeadingYawBase', 'aircraft'),
                ('gimbalRotateMode', 'absoluteAngle'),
                ('gimbalPitchRotateEnable', 1),
                ('gimbalPitchRotateAngle', _f(wp.gimbal_pitch_deg, 3)),
                ('gimbalRollRotateEnable', 0),
                ('gimbalRollRotateAngle', 0),
                ('gimbalYawRotateEnable', 0),
                ('gimbalYawRotateAngle', 0),
                ('gimbalRotateTimeEnable', 0),
                ('gimbalRotateTime', 0),
                ('payloadPositionIndex', 0),
            ],
        )
    ]
    if wp.hover_s > 0:
        acts.append(('hover', [('hoverTime', _f(wp.hover_s, 3))]))
    if wp.take_photo:
        acts.append(
            (
                'takePhoto',
                [
                    ('payloadPositionIndex', 0),
                    ('fileSuffix', f'ludo_wp{index}'),
                    ('useGlobalPayloadLensIndex', 1),
                ],
            )
        )
    group = _wpml_all(
        _wpml(parent, 'actionGroup'),
        [
            ('actionGroupId', index),
            ('actionGroupStartIndex', index),
            ('actionGroupEndIndex', index),
            ('actionGroupMode', 'sequence'),
        ],
    )
    _wpml(_wpml(group, 'actionTrigger'), 'actionTriggerType', 'reachPoint')
    for n, (func, params) in enumerate(acts):
        action = _wpml_all(_wpml(group, 'action'), [('actionId', n), ('actionActuatorFunc', func)])
        _wpml_all(_wpml(action, 'actionActuatorFuncParam'), params)


_POI_NONE = '0.000000,0.000000,0.000000'
_TURN_MODE = 'toPointAndStopWithDiscontinuityCurvature'


def _heading_and_turn(parent: Any, wp: Waypoint, template: bool) -> None:
    if template:
        _wpml(parent, 'useGlobalHeadingParam', 0)
    _wpml_all(
        _wpml(parent, 'waypointHeadingParam'),
        [
            ('waypointHeadingMode', 'smoothTransition'),
            ('waypointHeadingAngle', _f(wp.heading_signed_deg, 3)),
            ('waypointPoiPoint', _POI_NONE),
            ('waypointHeadingPathMode', 'followBadArc'),
        ],
    )
    if template:
        _wpml(parent, 'useGlobalTurnParam', 0)
    turn = _wpml(parent, 'waypointTurnParam')
    _wpml_all(turn, [('waypointTurnMode', _TURN_MODE), ('waypointTurnDampingDist', 0)])
    _wpml(parent, 'useStraightLine', 1)


def _placemark(parent: Any, index: int, wp: Waypoint, template: bool, home_alt: float) -> None:
    from lxml import etree

    pm = etree.SubElement(parent, f'{{{KML_NS}}}Placemark')
    point = etree.SubElement(pm, f'{{{KML_NS}}}Point')
    coordinates = etree.SubElement(point, f'{{{KML_NS}}}coordinates')
    coordinates.text = f'{wp.longitude:.9f},{wp.latitude:.9f}'
    _wpml(pm, 'index', index)
    if template:
        _wpml_all(
            pm,
            [
                ('ellipsoidHeight', _f(home_alt + wp.altitude_rel_m, 3)),
                ('height', _f(wp.altitude_rel_m, 3)),
                ('useGlobalHeight', 0),
                ('useGlobalSpeed', 0),
                ('waypointSpeed', _f(wp.speed_m_s, 3)),
            ],
        )
        _heading_and_turn(pm, wp, template=True)
        _wpml(pm, 'gimbalPitchAngle', _f(wp.gimbal_pitch_deg, 3))
    else:
        _wpml(pm, 'executeHeight', _f(wp.altitude_rel_m, 3))
        _wpml(pm, 'waypointSpeed', _f(wp.speed_m_s, 3))
        _heading_and_turn(pm, wp, template=False)
    _actions(pm, index, wp)


def _kml_document() -> tuple[Any, Any]:
    """A ``<kml>`` root with the KML 2.2 default and the WPML 1.0.2 ``wpml`` namespaces, and its
    ``Document``."""
    from lxml import etree

    root = etree.Element(f'{{{KML_NS}}}kml', nsmap={None: KML_NS, 'wpml': WPML_NS})
    return root, etree.SubElement(root, f'{{{KML_NS}}}Document')


def _kml_text(root: Any) -> str:
    """The document as DJI's files have it: a double-quoted UTF-8 declaration, 2-space indent."""
    from lxml import etree

    body = etree.tostring(root, encoding='UTF-8', pretty_print=True).decode('utf-8')
    return '<?xml version="1.0" encoding="UTF-8"?>\n' + body


def template_kml(
    waypoints: Sequence[Waypoint],
    home: tuple[float, float, float],
    author: str = 'ludo',
    now_ms: int | None = None,
) -> str:
    from lxml import etree

    now = int(time.time() * 1000) if now_ms is None else int(now_ms)
    speed = waypoints[0].speed_m_s
    root, doc = _kml_document()
    _wpml_all(doc, [('author', author), ('createTime', now), ('updateTime', now)])
    _mission_config(doc, home, speed, True)
    folder = etree.SubElement(doc, f'{{{KML_NS}}}Folder')
    _wpml_all(folder, [('templateType', 'waypoint'), ('templateId', 0)])
    coords = _wpml(folder, 'waylineCoordinateSysParam')
    _wpml_all(coords, [('coordinateMode', 'WGS84'), ('heightMode', 'relativeToStartPoint')])
    _wpml_all(
        folder,
        [
            ('autoFlightSpeed', _f(speed, 3)),
            ('globalHeight', _f(waypoints[0].altitude_rel_m, 3)),
            ('caliFlightEnable', 0),
            ('gimbalPitchMode', 'usePointSetting'),
        ],
    )
    _wpml_all(
        _wpml(folder, 'globalWaypointHeadingParam'),
        [
            ('waypointHeadingMode', 'smoothTransition'),
            ('waypointHeadingAngle', 0),
            ('waypointPoiPoint', _POI_NONE),
            ('waypointHeadingPathMode', 'followBadArc'),
        ],
    )
    _wpml_all(folder, [('globalWaypointTurnMode', _TURN_MODE), ('globalUseStraightLine', 1)])
    for n, wp in enumerate(waypoints):
        _placemark(folder, n, wp, True, home[2])
    payload = _wpml(folder, 'payloadParam')
    _wpml_all(payload, [('payloadPositionIndex', 0), ('imageFormat', 'wide')])
    return _kml_text(root)


def waylines_wpml(
    waypoints: Sequence[Waypoint], home: tuple[float, float, float], distance_m: float = 0.0
) -> str:
    from lxml import etree

    speed = waypoints[0].speed_m_s
    duration = distance_m / speed + sum(wp.hover_s for wp in waypoints)
    root, doc = _kml_document()
    _mission_config(doc, home, speed, False)
    folder = etree.SubElement(doc, f'{{{KML_NS}}}Folder')
    _wpml_all(
        folder,
        [
            ('templateId', 0),
            ('executeHeightMode', 'relativeToStartPoint'),
            ('waylineId', 0),
            ('distance', _f(distance_m, 3)),
            ('duration', _f(duration, 3)),
            ('autoFlightSpeed', _f(speed, 3)),
        ],
    )
    for n, wp in enumerate(waypoints):
        _placemark(folder, n, wp, False, home[2])
    return _kml_text(root)


def wpml_kmz(
    waypoints: Sequence[Waypoint],
    home: tuple[float, float, float],
    distance_m: float = 0.0,
    now_ms: int | None = None,
) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, 'w', zipfile.ZIP_DEFLATED) as kmz:
        kmz.writestr('wpmz/template.kml', template_kml(waypoints, home, now_ms=now_ms))
        kmz.writestr('wpmz/waylines.wpml', waylines_wpml(waypoints, home, distance_m))
    return buf.getvalue()


# Published WPML element names this writer uses, per file (DJI Cloud API "DJI WPML" pages:
# template.kml, waylines.wpml, common elements). check_wpml refuses anything else.
_COMMON = {
    'missionConfig',
    'flyToWaylineMode',
    'finishAction',
    'exitOnRCLost',
    'executeRCLostAction',
    'takeOffSecurityHeight',
    'globalTransitionalSpeed',
    'droneInfo',
    'droneEnumValue',
    'droneSubEnumValue',
    'payloadInfo',
    'payloadEnumValue',
    'payloadPositionIndex',
    'templateId',
    'autoFlightSpeed',
    'index',
    'waypointSpeed',
    'waypointHeadingParam',
    'waypointHeadingMode',
    'waypointHeadingAngle',
    'waypointPoiPoint',
    'waypointHeadingPathMode',
    'waypointTurnParam',
    'waypointTurnMode',
    'waypointTurnDampingDist',
    'useStraightLine',
    'actionGroup',
    'actionGroupId',
    'actionGroupStartIndex',
    'actionGroupEndIndex',
    'actionGroupMode',
    'actionTrigger',
    'actionTriggerType',
    'action',
    'actionId',
    'actionActuatorFunc',
    'actionActuatorFuncParam',
    'gimbalHeadingYawBase',
    'gimbalRotateMode',
    'gimbalPitchRotateEnable',
    'gimbalPitchRotateAngle',
    'gimbalRollRotateEnable',
    'gimbalRollRotateAngle',
    'gimbalYawRotateEnable',
    'gimbalYawRotateAngle',
    'gimbalRotateTimeEnable',
    'gimbalRotateTime',
    'hoverTime',
    'fileSuffix',
    'useGlobalPayloadLensIndex',
}
WPML_ELEMENTS = {
    'template.kml': _COMMON
    | {
        'author',
        'createTime',
        'updateTime',
        'takeOffRefPoint',
        'takeOffRefPointAGLHeight',
        'templateType',
        'waylineCoordinateSysParam',
        'coordinateMode',
        'heightMode',
        'globalHeight',
        'caliFlightEnable',
        'gimbalPitchMode',
        'globalWaypointHeadingParam',
        'globalWaypointTurnMode',
        'globalUseStraightLine',
        'ellipsoidHeight',
        'height',
        'useGlobalHeight',
        'useGlobalSpeed',
        'useGlobalHeadingParam',
        'useGlobalTurnParam',
        'gimbalPitchAngle',
        'payloadParam',
        'imageFormat',
    },
    'waylines.wpml': _COMMON
    | {'executeHeightMode', 'waylineId', 'distance', 'duration', 'executeHeight'},
}
_REQUIRED_MISSION_CONFIG = (
    'flyToWaylineMode',
    'finishAction',
    'exitOnRCLost',
    'takeOffSecurityHeight',
    'globalTransitionalSpeed',
    'droneInfo',
)
_ENUMS = {
    'flyToWaylineMode': {'safely', 'pointToPoint'},
    'finishAction': {'goHome', 'noAction', 'autoLand', 'gotoFirstWaypoint'},
    'exitOnRCLost': {'goContinue', 'executeLostAction'},
    'executeRCLostAction': {'goBack', 'landing', 'hover'},
    'heightMode': {'EGM96', 'relativeToStartPoint', 'aboveGroundLevel', 'realTimeFollowSurface'},
    'executeHeightMode': {'WGS84', 'relativeToStartPoint', 'realTimeFollowSurface'},
    'waypointHeadingMode': {'followWayline', 'manually', 'fixed', 'smoothTransition', 'towardPOI'},
    'actionActuatorFunc': {
        'takePhoto',
        'startRecord',
        'stopRecord',
        'focus',
        'zoom',
        'customDirName',
        'gimbalRotate',
        'rotateYaw',
        'hover',
        'gimbalEvenlyRotate',
        'orientedShoot',
        'panoShot',
        'recordPointCloud',
    },
    'actionTriggerType': {
        'reachPoint',
        'betweenAdjacentPoints',
        'multipleTiming',
        'multipleDistance',
    },
}


def check_wpml(name: str, data: bytes) -> Any:
    """Parse one WPML file with lxml and check it strictly; returns the root element.

    Well-formed XML, the KML 2.2 root with the WPML 1.0.2 namespace, only published element
    names, the required missionConfig elements, enumerated values from the published sets,
    placemark indices 0..n-1 and ``lon,lat`` coordinates in range. MissionError names the problem.
    """
    from lxml import etree

    try:
        root = etree.fromstring(data, etree.XMLParser(resolve_entities=False, no_network=True))
    except etree.XMLSyntaxError as exc:
        raise MissionError(f'{name}: not well-formed XML ({exc})') from None
    if root.tag != f'{{{KML_NS}}}kml' or root.nsmap.get('wpml') != WPML_NS:
        raise MissionError(
            f'{name}: root {root.tag} / wpml namespace {root.nsmap.get("wpml")!r} is not KML 2.2 '
            f'+ {WPML_NS}'
        )
    allowed = WPML_ELEMENTS[name]
    for el in root.iter():
        if not isinstance(el.tag, str):
            continue
        ns, _, local = el.tag[1:].partition('}')
        if ns == WPML_NS and local not in allowed:
            raise MissionError(f'{name}: element wpml:{local} is not a published {name} element')
        if ns == KML_NS and local not in {
            'kml',
            'Document',
            'Folder',
            'Placemark',
            'Point',
            'coordinates',
        }:
            raise MissionError(f'{name}: unexpected KML element {local}')
        if ns == WPML_NS and local in _ENUMS and (el.text or '') not in _ENUMS[local]:
            raise MissionError(
                f'{name}: wpml:{local} value {el.text!r} not in {sorted(_ENUMS[local])}'
            )
    ns = {'k': KML_NS, 'w': WPML_NS}
    config = root.find('k:Document/w:missionConfig', ns)
    if config is None:
        raise MissionError(f'{name}: no wpml:missionConfig')
    for req in _REQUIRED_MISSION_CONFIG:
        if config.find(f'w:{req}', ns) is None:
            raise MissionError(f'{name}: wpml:missionConfig lacks wpml:{req}')
    placemarks = root.findall('k:Document/k:Folder/k:Placemark', ns)
    if not placemarks:
        raise MissionError(f'{name}: no Placemark')
    for n, pm in enumerate(placemarks):
        index = pm.findtext('w:index', namespaces=ns)
        if index != str(n):
            raise MissionError(f'{name}: Placemark {n} has wpml:index {index!r}')
        lon, lat = (
            float(v) for v in pm.findtext('k:Point/k:coordinates', namespaces=ns).split(',')
        )
        if not (-180 <= lon <= 180 and -90 <= lat <= 90):
            raise MissionError(f'{name}: Placemark {n} coordinates {lon},{lat} out of range')
        for num in ('waypointSpeed', 'executeHeight', 'height'):
            text = pm.findtext(f'w:{num}', namespaces=ns)
            if text is not None:
                float(text)
    return root


def read_wpml(data: bytes) -> ExportedMission:
    """Waypoints of a .kmz written by ``wpml_kmz``
    (both files checked; waylines are what flies)."""
    try:
        kmz = zipfile.ZipFile(io.BytesIO(data))
    except zipfile.BadZipFile as exc:
        raise MissionError(f'.kmz: not a zip archive ({exc})') from None
    names = set(kmz.namelist())
    for need in ('wpmz/template.kml', 'wpmz/waylines.wpml'):
        if need not in names:
            raise MissionError(f'.kmz: {need} missing (has {sorted(names)})')
    template = check_wpml('template.kml', kmz.read('wpmz/template.kml'))
    waylines = check_wpml('waylines.wpml', kmz.read('wpmz/waylines.wpml'))
    ns = {'k': KML_NS, 'w': WPML_NS}
    ref = template.findtext('k:Document/w:missionConfig/w:takeOffRefPoint', namespaces=ns)
    home = tuple(float(v) for v in ref.split(','))
    out = []
    for pm in waylines.findall('k:Document/k:Folder/k:Placemark', ns):
        lon, lat = (
            float(v) for v in pm.findtext('k:Point/k:coordinates', namespaces=ns).split(',')
        )
        funcs = {
            a.findtext('w:actionActuatorFunc', namespaces=ns): a
            for a in pm.findall('w:actionGroup/w:action', ns)
        }
        pitch = float(
            funcs['gimbalRotate'].findtext(
                'w:actionActuatorFuncParam/w:gimbalPitchRotateAngle', namespaces=ns
            )
        )
        hover = (
            float(funcs['hover'].findtext('w:actionActuatorFuncParam/w:hoverTime', namespaces=ns))
            if 'hover' in funcs
            else 0.0
        )
        out.append(
            Waypoint(
                lat,
                lon,
                float(pm.findtext('w:executeHeight', namespaces=ns)),
                float(pm.findtext('w:waypointHeadingParam/w:waypointHeadingAngle', namespaces=ns))
                % 360.0,
                pitch,
                float(pm.findtext('w:waypointSpeed', namespaces=ns)),
                hover,
                'takePhoto' in funcs,
            )
        )
    return ExportedMission(home, out, None)  # type: ignore[arg-type]


# --- one entry point ------------------------------------------------------------------------
def export_bytes(
    fmt: str,
    waypoints: Sequence[Waypoint],
    home: tuple[float, float, float],
    distance_m: float = 0.0,
    gimbal: str = 'pitchyaw',
) -> bytes:
    """File content of ``waypoints`` in format ``fmt`` (plan | wpl | wpml)."""
    if fmt not in FORMATS:
        raise MissionError(f'unknown mission format {fmt!r}; known: {", ".join(FORMATS)}')
    if not waypoints:
        raise MissionError('nothing to export: no waypoints')
    if fmt == 'wpml':
        return wpml_kmz(waypoints, home, distance_m)
    mission = build_mission(waypoints, home, gimbal=gimbal, takeoff=True, rtl=True)
    if fmt == 'plan':
        return (
            json.dumps(plan_json(mission, home, waypoints[0].speed_m_s), indent=4, allow_nan=False)
            + '\n'
        ).encode()
    return wpl_text(mission).encode()


def read_export(fmt: str, data: bytes) -> ExportedMission:
    if fmt == 'plan':
        return read_plan(data)
    if fmt == 'wpl':
        return read_wpl(data.decode())
    if fmt == 'wpml':
        return read_wpml(data)
    raise MissionError(f'unknown mission format {fmt!r}; known: {", ".join(FORMATS)}')


def write_export(
    path: Path | str,
    fmt: str,
    waypoints: Sequence[Waypoint],
    home: tuple[float, float, float],
    distance_m: float = 0.0,
) -> Path:
    path = Path(path)
    path.write_bytes(export_bytes(fmt, waypoints, home, distance_m))
    return path
