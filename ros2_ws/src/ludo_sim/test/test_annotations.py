"""Writers/parsers of ludo_sim.annotations: round trips, field-name variants, clear errors."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest

from ludo_sim.annotations import (
    FIELD_ALIASES,
    FULLY_OCCLUDED_BOX,
    MASK_CLASSES,
    PanoramaAnnotation,
    PanoramaObject,
    ViewAnnotation,
    read_fly_datas,
    read_panorama_annotation,
    read_slice_annotation,
    write_fly_datas,
    write_panorama_annotation,
    write_slice_annotation,
)
from ludo_sim.layout import EnvId

ENV = EnvId('3', 2, 4)
STEM = 'index_x_-200_y_40_z_150_rav4_scene_3-2-4'


def _slice(**kw) -> ViewAnnotation:
    base = dict(
        env=ENV,
        target_id=7,
        class_key='rav4',
        rel_x=-200.0,
        rel_y=40.0,
        rel_z=150.0,
        image_width=300,
        image_height=300,
        bbox=(101, 97, 188, 203),
        occlusion='partial',
        visible_fraction=0.3141592653589793,
        uav_lat=31.123456789012345,
        uav_lon=121.98765432101234,
        uav_alt=150.0,
        camera_azimuth=78.69006752597979,
        camera_pitch=-36.31588760834,
        target_lat=31.1230001,
        target_lon=121.9870002,
        target_orientation=263.5,
        slice_path=f'3/3-2/3-2-4/3-2-4-150/cut_datas/{STEM}.png',
        mask_path=f'3/3-2/3-2-4/3-2-4-150/cut_datas/{STEM}.mask.png',
    )
    base.update(kw)
    return ViewAnnotation(**base)


def _panorama() -> PanoramaAnnotation:
    return PanoramaAnnotation(
        env=ENV,
        rel_x=-200.0,
        rel_y=40.0,
        rel_z=150.0,
        image_width=320,
        image_height=240,
        uav_lat=31.1,
        uav_lon=121.9,
        uav_alt=150.0,
        camera_azimuth=78.7,
        camera_pitch=-36.3,
        objects=(
            PanoramaObject(0, 'rav4', (10, 20, 30, 40), 'none', 1.0),
            PanoramaObject(1, 'tiger', (50, 60, 70, 80), 'full', 0.0),
            PanoramaObject(2, 'atsl', (99, 99, 201, 201), 'partial', 0.25),
        ),
        image_path='3/3-2/3-2-4/3-2-4-150/datas/index_x_-200_y_40_z_150_all_scene_3-2-4.jpg',
    )


def test_slice_xml_round_trip_is_exact(tmp_path: Path) -> None:
    ann = _slice()
    write_slice_annotation(tmp_path / f'{STEM}.xml', ann)
    assert read_slice_annotation(tmp_path / f'{STEM}.xml') == ann


@pytest.mark.parametrize('umask, mode', [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_follow_the_umask(tmp_path: Path, umask: int, mode: int) -> None:
    old = os.umask(umask)
    try:
        write_slice_annotation(tmp_path / f'{STEM}.xml', _slice())
        write_panorama_annotation(tmp_path, _panorama())
        write_fly_datas(tmp_path, [_panorama()])
    finally:
        os.umask(old)
    written = [p for p in tmp_path.rglob('*') if p.is_file()]
    assert len(written) == 4
    assert {p.name: oct(p.stat().st_mode & 0o777) for p in written} == {
        p.name: oct(mode) for p in written
    }
    assert not [p for p in tmp_path.rglob('.*.tmp')]


def test_fully_occluded_slice_round_trip(tmp_path: Path) -> None:
    ann = _slice(bbox=FULLY_OCCLUDED_BOX, occlusion='full', visible_fraction=0.0, mask_path=None)
    write_slice_annotation(tmp_path / f'{STEM}.xml', ann)
    back = read_slice_annotation(tmp_path / f'{STEM}.xml')
    assert back == ann and not back.localisable


def test_full_box_means_not_localisable_even_if_field_disagrees(tmp_path: Path) -> None:
    write_slice_annotation(
        tmp_path / f'{STEM}.xml', _slice(bbox=FULLY_OCCLUDED_BOX, occlusion='partial')
    )
    assert read_slice_annotation(tmp_path / f'{STEM}.xml').occlusion == 'full'


def test_panorama_xml_and_json_round_trip(tmp_path: Path) -> None:
    pano = _panorama()
    write_panorama_annotation(tmp_path, pano)
    xml = tmp_path / 'Annotations' / f'{pano.stem}.xml'
    js = tmp_path / 'temp' / f'{pano.stem}.json'
    assert read_panorama_annotation(xml) == pano
    assert read_panorama_annotation(js) == pano
    doc = json.loads(js.read_text())
    assert doc['shapes'][0]['shape_type'] == 'rectangle' and doc['imageWidth'] == 320
    assert doc['shapes'][1]['group_id'] == 1 and doc['ludo']['env'] == '3-2-4'
    # in a panorama [99, 99, 201, 201] is an ordinary box, not the slice convention
    assert read_panorama_annotation(xml).objects[2].occlusion == 'partial'


def test_fly_datas_round_trip(tmp_path: Path) -> None:
    pano = _panorama()
    write_fly_datas(tmp_path, [pano])
    text = (tmp_path / 'fly_datas').read_text().splitlines()
    assert text[0] == 'stem,lon,lat,alt,yaw,pitch'
    (rec,) = read_fly_datas(tmp_path / 'fly_datas')
    assert (rec.stem, rec.lon, rec.lat, rec.alt, rec.yaw, rec.pitch) == (
        pano.stem,
        pano.uav_lon,
        pano.uav_lat,
        pano.uav_alt,
        pano.camera_azimuth,
        pano.camera_pitch,
    )


VARIANT_XML = """<?xml version="1.0"?>
<annotation>
  <folder>cut_datas</folder>
  <filename>{stem}.png</filename>
  <size><width>300</width><height>300</height><depth>3</depth></size>
  <Latitude>31.5</Latitude><LONGITUDE>121.25</LONGITUDE><Altitude>152.5</Altitude>
  <gimbal_yaw>12.5</gimbal_yaw><Gimbal-Pitch>-45</Gimbal-Pitch>
  <object>
    <name>Toyota RAV4</name>
    <occluded>1</occluded>
    <latitude>31.4</latitude><longitude>121.2</longitude><heading>90</heading>
    <bndbox><xmin>100.4</xmin><ymin>110</ymin><xmax>190</xmax><ymax>200.6</ymax></bndbox>
  </object>
</annotation>
"""


def test_xml_field_name_variants_and_file_name_fallbacks(tmp_path: Path) -> None:
    path = tmp_path / f'{STEM}.xml'
    path.write_text(VARIANT_XML.format(stem=STEM))
    ann = read_slice_annotation(path)
    # from the name
    assert ann.env == ENV and (ann.rel_x, ann.rel_y, ann.rel_z) == (
        -200.0,
        40.0,
        150.0,
    )
    # no id: one target per class -> class index
    assert ann.class_key == 'rav4' and ann.target_id == 0
    assert (ann.uav_lat, ann.uav_lon, ann.uav_alt) == (31.5, 121.25, 152.5)
    assert (ann.camera_azimuth, ann.camera_pitch) == (12.5, -45.0)
    assert (ann.target_lat, ann.target_lon, ann.target_orientation) == (31.4, 121.2, 90.0)
    assert ann.bbox == (100, 110, 190, 201) and ann.occlusion == 'partial'
    assert math.isnan(ann.visible_fraction)  # not given for a partial target: unknown
    assert ann.slice_path == f'3/3-2/3-2-4/3-2-4-150/cut_datas/{STEM}.png'
    assert ann.mask_path is None


def test_xml_paths_relative_to_root_when_given(tmp_path: Path) -> None:
    cut = tmp_path / 'somewhere' / 'cut_datas'
    cut.mkdir(parents=True)
    (cut / f'{STEM}.xml').write_text(VARIANT_XML.format(stem=STEM))
    (cut / f'{STEM}.jpg').write_bytes(b'')
    (cut / f'{STEM}.mask.png').write_bytes(b'')
    ann = read_slice_annotation(cut / f'{STEM}.xml', root=tmp_path)
    assert ann.slice_path == f'somewhere/cut_datas/{STEM}.jpg'
    assert ann.mask_path == f'somewhere/cut_datas/{STEM}.mask.png'


def test_labelme_json_slice_with_variants(tmp_path: Path) -> None:
    doc = {
        'version': '2.4.0',
        'flags': {},
        'imagePath': f'{STEM}.png',
        'imageHeight': 300,
        'imageWidth': 300,
        'shapes': [
            {
                'label': 'rav4',
                'shape_type': 'rectangle',
                'group_id': 3,
                'points': [[190, 200], [100, 110]],
                'attributes': {
                    'occlusion': 'none',
                    'target_lat': 31.0,
                    'Target-Lon': 121.0,
                    'orientation': 45.0,
                },
            }
        ],
        'ludo': {'environment': '3-2-4', 'camera_yaw': 10.0, 'uav_latitude': 31.1, 'lon': 121.1},
    }
    path = tmp_path / f'{STEM}.json'
    path.write_text(json.dumps(doc))
    ann = read_slice_annotation(path)
    assert ann.bbox == (100, 110, 190, 200) and ann.target_id == 3 and ann.occlusion == 'none'
    assert ann.visible_fraction == 1.0 and ann.camera_azimuth == 10.0
    assert (ann.uav_lat, ann.uav_lon, ann.target_lat, ann.target_lon) == (31.1, 121.1, 31.0, 121.0)
    assert ann.target_orientation == 45.0
    assert ann.slice_path.endswith(f'cut_datas/{STEM}.png')


def test_fly_datas_variants(tmp_path: Path) -> None:
    p = tmp_path / 'fly_datas'
    p.write_text(
        '# exported\nName\tLatitude\tLongitude\tAltitude\tGimbal_Yaw\tGimbal_Pitch\n'
        'index_x_0_y_0_z_120_all_scene_1-1-1.JPG\t31.0\t121.0\t120\t0\t-90\n'
    )
    (rec,) = read_fly_datas(p)
    assert (rec.stem, rec.lat, rec.lon, rec.alt, rec.yaw, rec.pitch) == (
        'index_x_0_y_0_z_120_all_scene_1-1-1',
        31.0,
        121.0,
        120.0,
        0.0,
        -90.0,
    )
    # no header: written order
    p.write_text('index_x_0_y_0_z_120_all_scene_1-1-1 121.0 31.0 120 5 -80\n')
    (rec,) = read_fly_datas(p)
    assert (rec.lon, rec.lat, rec.yaw) == (121.0, 31.0, 5.0)


@pytest.mark.parametrize(
    'edit, expected',
    [
        (lambda t: t[: len(t) // 2], 'malformed XML'),
        (
            lambda t: t.replace('<name>Toyota RAV4</name>', '<name>Trabant</name>'),
            "unknown class 'Trabant'",
        ),
        (
            lambda t: t.replace('<xmin>100.4</xmin>', '<xmin>abc</xmin>'),
            "'xmin' of the object has value 'abc'",
        ),
        (
            lambda t: t.replace('<occluded>1</occluded>', '<occluded>sometimes</occluded>'),
            "'sometimes'",
        ),
        (
            lambda t: t.replace('<occluded>1</occluded>', ''),
            "'occlusion' of the object is missing",
        ),
        (lambda t: t.replace('<width>300</width>', ''), "'image_width' is missing"),
        (lambda t: t.replace('<xmax>190</xmax>', '<xmax>50</xmax>'), 'below xmin'),
        (lambda t: t.replace('annotation>', 'doc>'), 'expected <annotation>'),
    ],
)
def test_slice_parse_errors_name_file_field_value(tmp_path: Path, edit, expected: str) -> None:
    path = tmp_path / f'{STEM}.xml'
    path.write_text(edit(VARIANT_XML.format(stem=STEM)))
    with pytest.raises(ValueError) as err:
        read_slice_annotation(path)
    assert str(path) in str(err.value) and expected in str(err.value)


def test_class_in_file_name_must_match_annotation(tmp_path: Path) -> None:
    path = tmp_path / f'{STEM.replace("rav4", "tiger")}.xml'
    path.write_text(VARIANT_XML.format(stem=STEM))
    with pytest.raises(ValueError, match="file name says 'tiger'"):
        read_slice_annotation(path)


def test_json_and_fly_errors(tmp_path: Path) -> None:
    p = tmp_path / 'x.json'
    p.write_text('{"shapes": [')
    with pytest.raises(ValueError, match='malformed JSON'):
        read_panorama_annotation(p)
    p.write_text(json.dumps({'shapes': [{'label': 'rav4', 'points': 'nope'}]}))
    with pytest.raises(ValueError, match=r'shapes\[0\]\.points'):
        read_panorama_annotation(p)
    f = tmp_path / 'fly_datas'
    f.write_text(
        'stem,lon,lat,alt,yaw,pitch\nindex_x_0_y_0_z_120_all_scene_1-1-1,121,north,1,2,3\n'
    )
    with pytest.raises(ValueError, match=r"line 2: field 'lat' has value 'north'"):
        read_fly_datas(f)
    f.write_text('stem,lon,alt\n')
    with pytest.raises(ValueError, match="no 'lat' column"):
        read_fly_datas(f)


def test_alias_table_is_unambiguous_within_a_scope() -> None:
    for scope, table in FIELD_ALIASES.items():
        seen: dict[str, str] = {}
        for canonical, aliases in table.items():
            for a in aliases:
                assert seen.setdefault(a, canonical) == canonical, (scope, a)


def test_mask_classes_are_the_documented_ids() -> None:
    assert MASK_CLASSES == {'ground': 0, 'target': 1, 'vehicle': 2, 'tree': 3, 'building': 4}


def test_writes_are_atomic_no_temp_files_left(tmp_path: Path) -> None:
    write_slice_annotation(tmp_path / f'{STEM}.xml', _slice())
    write_panorama_annotation(tmp_path, _panorama())
    leftovers = [p for p in tmp_path.rglob('.*') if p.is_file()]
    assert leftovers == []
