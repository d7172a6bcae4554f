"""Tests of core.templates (ISO/IEC 19794-2:2005, ANSI/INCITS 378-2004) and `fpstation template`.

Real records from ../shared/data are the reference: the reader must agree with the worked examples.
"""
from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from core.minutia import Minutia, MinutiaType, direction_vector
from core.templates import (ExtendedDataBlock, Template, TemplateError, TemplateFormat,
                            TemplateFormatError, TemplateValueError, TruncatedTemplateError, View,
                            ansi_angle_to_radians, detect_format, ppcm_to_ppi, ppi_to_ppcm,
                            radians_to_ansi_angle,
                            radians_to_iso_angle, read_template, save_template,
                            template_from_minutiae, write_ansi, write_iso, write_template)
from station.cli import main as cli_main

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
FORMATS = DATA / "minutiae-formats"
ISO_EXAMPLE = FORMATS / "iso19794-2-2005" / "annex-c2-example.iso"
ANSI_EXAMPLE = FORMATS / "ansi378-2004" / "annex-b2-example.ansi"

needs_data = pytest.mark.skipif(not FORMATS.is_dir(), reason=f"real data {DATA} is not present")

ISO = TemplateFormat.ISO_19794_2_2005
ANSI = TemplateFormat.ANSI_378_2004


# --- the worked examples -------------------------------------------------------------------------

@needs_data
def test_iso_annex_c2_example_reads_with_a_length_warning():
    t = read_template(ISO_EXAMPLE)
    assert t.format == ISO
    assert (t.width, t.height, t.x_resolution, t.y_resolution) == (512, 512, 197, 197)
    assert t.x_ppi == pytest.approx(500.38)
    assert (t.equipment_compliance, t.equipment_id) == (0, 0xB5)
    assert [(v.finger_position, v.view_number, v.impression_type, v.finger_quality, len(v.minutiae))
            for v in t.views] == [(7, 0, 0, 90, 27), (2, 0, 0, 70, 22)]
    assert t.views[0].finger_label == "left index"
    first = t.views[0].minutiae[0]
    assert (first.x, first.y, first.type, first.quality) == (100, 14, MinutiaType.ENDING, 90)
    assert math.degrees(first.direction) == pytest.approx(80 * 360 / 256)  # 112.5 degrees
    third = t.views[0].minutiae[2]
    assert (third.x, third.y, third.type) == (55, 18, MinutiaType.BIFURCATION)
    assert t.views[0].extended_blocks == []
    assert t.views[1].extended_blocks == [ExtendedDataBlock(1, bytes.fromhex("0101140c050705"))]
    assert t.views[1].extended_blocks[0].kind == "ridge count data"
    assert len(t.warnings) == 1 and "340" in t.warnings[0] and "341" in t.warnings[0]


@needs_data
def test_iso_example_is_rejected_in_strict_mode():
    with pytest.raises(TemplateFormatError, match="declares 340 bytes.*ends at byte 341"):
        read_template(ISO_EXAMPLE, tolerant=False)


@needs_data
def test_iso_example_rewrites_identically_except_its_wrong_length_field():
    raw = ISO_EXAMPLE.read_bytes()
    out = write_iso(read_template(raw))
    assert len(out) == len(raw) == 341
    assert struct.unpack(">I", out[8:12]) == (341,)
    assert out[:8] + out[12:] == raw[:8] + raw[12:]
    assert read_template(out, tolerant=False) == read_template(raw)


@needs_data
def test_ansi_annex_b2_example_reads_strictly_and_rewrites_byte_for_byte():
    raw = ANSI_EXAMPLE.read_bytes()
    t = read_template(raw, tolerant=False)
    assert t.format == ANSI and t.warnings == []
    assert (t.product_owner, t.product_type, t.equipment_id) == (0x0042, 0x0011, 0xB5)
    assert (t.width, t.height, t.x_resolution, len(t.views)) == (512, 512, 197, 2)
    assert math.degrees(t.views[0].minutiae[0].direction) == pytest.approx(112.0)  # 56 x 2 deg
    assert write_ansi(t) == raw


@needs_data
def test_ansi_and_iso_examples_hold_the_same_minutiae_in_the_same_angle_convention():
    iso, ansi = read_template(ISO_EXAMPLE), read_template(ANSI_EXAMPLE)
    assert len(iso.views) == len(ansi.views)
    for vi, va in zip(iso.views, ansi.views):
        assert (vi.finger_position, vi.finger_quality) == (va.finger_position, va.finger_quality)
        assert vi.extended_blocks == va.extended_blocks
        for mi, ma in zip(vi.minutiae, va.minutiae, strict=True):
            assert (mi.x, mi.y, mi.type, mi.quality) == (ma.x, ma.y, ma.type, ma.quality)
            # both quantise one true angle: at most half an ISO step plus half an ANSI step apart
            diff = math.degrees(abs(mi.direction - ma.direction))
            assert min(diff, 360 - diff) <= 360 / 512 + 1.0 + 1e-9


@needs_data
@pytest.mark.parametrize("cut", [1, 2, 3])
def test_truncated_files_are_rejected_naming_expected_and_found(cut):
    name = f"101_1_truncate_{cut}_byte{'s' if cut > 1 else ''}.iso"
    for tolerant in (True, False):
        with pytest.raises(TruncatedTemplateError) as info:
            read_template(FORMATS / "truncated" / name, tolerant=tolerant)
        assert (info.value.expected, info.value.found) == (30, 30 - cut)
        assert "30 bytes" in str(info.value) and f"{30 - cut} were found" in str(info.value)


@needs_data
def test_padded_files_are_accepted_tolerantly_and_rejected_strictly():
    probe, mate, impostor = (read_template(FORMATS / "padded" / f"iso-{n}.dat")
                             for n in ("probe", "matching", "nonmatching"))
    assert [len(t.views[0].minutiae) for t in (probe, mate, impostor)] == [38, 38, 39]
    assert (probe.width, probe.height, impostor.width, impostor.height) == (224, 288, 208, 320)
    assert probe.views[0].extended_blocks == [ExtendedDataBlock(0x0144, b"\x97")]
    assert probe.views[0].extended_blocks[0].kind == "vendor-defined"
    assert probe == mate and probe != impostor
    assert any("121 bytes follow the record (all zero" in w for w in probe.warnings)
    with pytest.raises(TemplateFormatError, match="121 bytes follow"):
        read_template(FORMATS / "padded" / "iso-probe.dat", tolerant=False)
    raw = (FORMATS / "padded" / "iso-probe.dat").read_bytes()
    assert write_iso(probe) == raw[:struct.unpack(">I", raw[8:12])[0]]


#: Every SecuGen template set under ../shared/data (PROVENANCE.md): files, and the fewest, most
#: and total minutiae, counted from the raw bytes (the minutia count is byte 27 of a one-view
#: record), not by the reader under test.
SECUGEN_SETS = {
    "fvc2002/iso-templates-secugen/DB1_B": (80, 13, 61, 2719),
    "fvc2002/iso-templates-secugen/DB2_B": (40, 25, 69, 1579),
    "fvc2002/iso-templates-secugen/DB3_B": (80, 13, 49, 2114),
    "fvc2002/iso-templates-secugen/DB4_B": (80, 17, 38, 2124),
    "fvc2004/iso-templates-secugen/DB3_B": (80, 21, 72, 3641),
    "fvc2004/iso-templates-secugen/DB4_B": (80, 15, 67, 3024),
}


@needs_data
def test_the_secugen_sets_listed_are_all_there_are():
    found = {str(d.relative_to(DATA)) for d in DATA.glob("fvc*/iso-templates-secugen/DB*_B")}
    assert found == set(SECUGEN_SETS), "a SecuGen set was added or removed: list its counts above"


@needs_data
@pytest.mark.parametrize("folder", sorted(SECUGEN_SETS))
def test_every_secugen_template_reads_strictly_in_its_300x400_frame(folder):
    files = sorted((DATA / folder).glob("*.iso"))
    n_files, fewest, most, total = SECUGEN_SETS[folder]
    assert len(files) == n_files
    counts = []
    for f in files:
        raw = f.read_bytes()
        t = read_template(raw, tolerant=False)
        assert t.format == ISO and (t.width, t.height, t.x_resolution, t.y_resolution) == \
            (300, 400, 197, 197), f.name
        assert len(t.views) == 1 and t.views[0].finger_quality == 0, f.name
        xy = np.array([(m.x, m.y) for m in t.views[0].minutiae])
        assert (xy >= 0).all() and (xy[:, 0] < 300).all() and (xy[:, 1] < 400).all(), f.name
        assert write_iso(t) == raw, f"{f.name} does not rewrite byte-identically"
        counts.append(len(t.views[0].minutiae))
    assert (min(counts), max(counts), sum(counts)) == (fewest, most, total)


# --- conventions, detection, construction --------------------------------------------------------

def test_angle_and_resolution_conversions():
    assert ppi_to_ppcm(500) == 197 and ppi_to_ppcm(569) == 224 and ppi_to_ppcm(1000) == 394
    assert ppcm_to_ppi(197) == pytest.approx(500.38)
    assert radians_to_iso_angle(math.pi / 2) == 64 and radians_to_iso_angle(2 * math.pi - 1e-9) == 0
    assert radians_to_ansi_angle(math.pi / 2) == 45
    assert radians_to_ansi_angle(math.radians(359.5)) == 0
    # ISO angle 64 (90 degrees counter-clockwise as displayed) points up the image: -y
    t = read_template(write_iso(template_from_minutiae(
        [Minutia(10, 20, math.pi / 2)], width=50, height=50)))
    assert np.allclose(direction_vector(t.views[0].minutiae[0].direction), [0.0, -1.0])


def test_template_from_minutiae_fills_and_checks_fields():
    ms = [Minutia(0.4, 9.6, 1.0, MinutiaType.BIFURCATION, 55), Minutia(-0.3, 3.0, 0.0)]
    t = template_from_minutiae(ms, width=10, height=10, ppi=500, finger_position=2)
    assert (t.width, t.height, t.x_resolution, t.y_resolution) == (10, 10, 197, 197)
    assert [(m.x, m.y) for m in t.views[0].minutiae] == [(0, 9), (0, 3)]
    assert t.views[0].finger_position == 2 and t.views[0].minutiae[0].quality == 55
    with pytest.raises(TemplateValueError, match="minutia 1 at .* outside the 10x10"):
        template_from_minutiae([Minutia(12, 1, 0)], width=10, height=10)
    with pytest.raises(TemplateValueError, match="at most 255"):
        template_from_minutiae([Minutia(1, 1, 0)] * 256, width=10, height=10)
    with pytest.raises(TemplateValueError, match="image size"):
        template_from_minutiae([], width=0, height=10)
    with pytest.raises(TemplateValueError, match="finger position"):
        template_from_minutiae([], width=10, height=10, finger_position=300)


def test_writer_rejects_fields_out_of_range():
    t = Template(ISO, 100, 100, 197, 197, [View(minutiae=[Minutia(20000, 1, 0)])])
    with pytest.raises(TemplateValueError, match="minutia 1: x is 20000"):
        write_iso(t)
    t.views[0].minutiae[0] = Minutia(float("nan"), 1, 0)
    with pytest.raises(TemplateValueError, match="not finite"):
        write_ansi(t)


def test_large_ansi_record_uses_the_four_byte_length_and_is_detected():
    views = [View(i % 11, i % 16, 0, 50, [Minutia(k, k, k * 0.1, MinutiaType(k % 3), k % 101)
                                          for k in range(255)]) for i in range(50)]
    t = Template(ANSI, 300, 300, 197, 197, views, product_owner=1, product_type=2)
    raw = write_ansi(t)
    assert len(raw) > 0xFFFF and raw[8:10] == b"\0\0"
    assert struct.unpack(">I", raw[10:14]) == (len(raw),)
    assert detect_format(raw) == ANSI
    back = read_template(raw, tolerant=False)
    assert back == Template(ANSI, 300, 300, 197, 197, [
        View(v.finger_position, v.view_number, 0, 50,
             [Minutia(m.x, m.y, ansi_angle_to_radians(radians_to_ansi_angle(m.direction)), m.type,
                      m.quality) for m in v.minutiae]) for v in views],
        product_owner=1, product_type=2)
    iso_raw = write_iso(back)  # and a large ISO record is told apart from ANSI too
    assert iso_raw[8:10] != b"\0\0" and detect_format(iso_raw) == ISO


def test_not_a_record_and_unsupported_versions_are_named():
    with pytest.raises(TemplateFormatError, match="not a finger-minutiae record"):
        read_template(b"\x89PNG\r\n\x1a\n" + bytes(40))
    with pytest.raises(TemplateFormatError, match="version b' 30\\\\x00' is not supported"):
        read_template(b"FMR\0 30\0" + bytes(40))
    with pytest.raises(TruncatedTemplateError, match="header"):
        read_template(b"FMR\0 2")
    with pytest.raises(TemplateError, match="cannot read template file"):
        read_template("/nonexistent/t.iso")
    with pytest.raises(TemplateError, match="bytes or a file path"):
        read_template(12)


def test_strict_mode_rejects_reserved_values_the_tolerant_reader_reports():
    raw = bytearray(write_iso(template_from_minutiae(
        [Minutia(5, 5, 0.0), Minutia(6, 6, 0.0)], width=10, height=10)))
    raw[28] |= 0xC0  # first minutia: type code 11 (reserved)
    raw[36] = 0x00  # second minutia: y high byte 0, low byte -> y = 250, outside the image
    raw[37] = 250
    t = read_template(bytes(raw))
    assert t.views[0].minutiae[0].type == MinutiaType.OTHER
    assert any("reserved type code 11" in w for w in t.warnings)
    assert any("outside the 10x10 image" in w for w in t.warnings)
    with pytest.raises(TemplateFormatError, match="strict mode"):
        read_template(bytes(raw), tolerant=False)
    ansi = bytearray(write_ansi(template_from_minutiae([Minutia(5, 5, 0.0)], width=10, height=10)))
    ansi[34] = 200  # angle code above 179
    assert any("angle code 200" in w for w in read_template(bytes(ansi)).warnings)


def test_malformed_extended_data_is_kept_raw_and_written_back():
    t = template_from_minutiae([Minutia(1, 1, 0)], width=10, height=10)
    t.views[0].extended_blocks = [ExtendedDataBlock(2, b"\x01\x02")]
    raw = bytearray(write_iso(t))
    raw[-4:-2] = b"\x00\x40"  # the block now claims 64 bytes
    back = read_template(bytes(raw))
    assert back.views[0].extended_blocks == [] and len(back.views[0].extended_trailer) == 6
    assert any("declares 64 bytes" in w for w in back.warnings)
    assert write_iso(back) == bytes(raw)


def test_save_template_writes_the_encoded_record(tmp_path):
    t = template_from_minutiae([Minutia(1, 2, 3)], width=10, height=10, format=ANSI)
    data = save_template(t, tmp_path / "t.ansi")
    assert (tmp_path / "t.ansi").read_bytes() == data == write_template(t)
    assert read_template(tmp_path / "t.ansi") == t


# --- property tests -------------------------------------------------------------------------------

@st.composite
def templates(draw, fmt, max_minutiae=100):
    width = draw(st.integers(1, 2000))
    height = draw(st.integers(1, 2000))
    steps = 256 if fmt == ISO else 180
    views = []
    for _ in range(draw(st.integers(1, 4))):
        rows = draw(st.lists(st.tuples(st.integers(0, width - 1), st.integers(0, height - 1),
                                       st.integers(0, steps - 1),
                                       st.sampled_from(list(MinutiaType)), st.integers(0, 100)),
                             max_size=max_minutiae))
        minutiae = [Minutia(float(x), float(y), a * 2 * math.pi / steps, kind, q)
                    for x, y, a, kind, q in rows]
        blocks = draw(st.lists(st.builds(ExtendedDataBlock, st.integers(0, 0xFFFF),
                                         st.binary(max_size=20)), max_size=2))
        views.append(View(draw(st.integers(0, 10)), draw(st.integers(0, 15)),
                          draw(st.sampled_from([0, 1, 2, 3, 8])), draw(st.integers(0, 100)),
                          minutiae, blocks))
    return Template(fmt, width, height, draw(st.integers(1, 1000)), draw(st.integers(1, 1000)),
                    views, equipment_compliance=draw(st.integers(0, 15)),
                    equipment_id=draw(st.integers(0, 0xFFF)),
                    product_owner=draw(st.integers(0, 0xFFFF)) if fmt == ANSI else 0,
                    product_type=draw(st.integers(0, 0xFFFF)) if fmt == ANSI else 0)


FAST = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FAST
@given(templates(ISO))
def test_iso_round_trip_is_exact(t):
    back = read_template(write_iso(t), tolerant=False)
    assert back == t and back.warnings == []


@FAST
@given(templates(ANSI))
def test_ansi_round_trip_is_exact(t):
    back = read_template(write_ansi(t), tolerant=False)
    assert back == t and back.warnings == []


@FAST
@given(templates(ANSI), st.sampled_from([write_iso, write_ansi]))
def test_written_templates_keep_image_size_and_resolution(t, writer):
    back = read_template(writer(t))
    assert (back.width, back.height, back.x_resolution, back.y_resolution) == \
        (t.width, t.height, t.x_resolution, t.y_resolution)
    assert [len(v.minutiae) for v in back.views] == [len(v.minutiae) for v in t.views]


@FAST
@given(templates(ISO), st.sampled_from([write_iso, write_ansi]), st.data())
def test_any_truncation_raises_truncated_template_error(t, writer, data):
    raw = writer(t)
    cut = data.draw(st.integers(0, len(raw) - 1))
    with pytest.raises(TruncatedTemplateError) as info:
        read_template(raw[:cut])
    assert info.value.found == cut and info.value.expected > cut


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(templates(ISO, max_minutiae=20), st.sampled_from([write_iso, write_ansi]), st.data(),
       st.booleans())
def test_corrupted_records_raise_only_template_errors(t, writer, data, tolerant):
    raw = bytearray(writer(t))
    for _ in range(data.draw(st.integers(1, 6))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    raw = raw[:data.draw(st.integers(0, len(raw)))] + data.draw(st.binary(max_size=8))
    try:
        read_template(bytes(raw), tolerant=tolerant)
    except TemplateError:
        pass


# --- the command ---------------------------------------------------------------------------------

@needs_data
def test_cli_show_prints_header_views_and_minutiae(capsys):
    assert cli_main(["template", "show", str(ISO_EXAMPLE)]) == 0
    out = capsys.readouterr().out
    assert "ISO/IEC 19794-2:2005, version 2.0, 341 bytes" in out
    assert "image 512 x 512 pixels, resolution 197 x 197 pixels/cm (500.4 x 500.4 ppi)" in out
    assert "warning: the header declares 340 bytes" in out
    assert "view 1: left index (position 7)" in out and "finger quality 90, 27 minutiae" in out
    assert "    1    100     14   112.500  ending       90" in out
    assert "type 0x0001 (ridge count data), 7 bytes" in out


@needs_data
def test_cli_show_json_and_errors(capsys):
    assert cli_main(["template", "show", str(ANSI_EXAMPLE), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["format"] == "ANSI/INCITS 378-2004" and doc["x_ppi"] == pytest.approx(500.38)
    assert [v["minutiae_count"] for v in doc["views"]] == [27, 22]
    assert doc["views"][0]["minutiae"][0] == {"x": 100.0, "y": 14.0, "angle_deg": 112.0,
                                              "type": "ending", "quality": 90}
    cut = FORMATS / "truncated" / "101_1_truncate_2_bytes.iso"
    assert cli_main(["template", "show", str(cut)]) == 1
    err = capsys.readouterr().err
    assert err.startswith(f"fpstation template: error: {cut}: template is truncated")
    assert "28 were found" in err
    assert cli_main(["template", "show", "--strict", str(ISO_EXAMPLE)]) == 1
    assert "strict mode" in capsys.readouterr().err
