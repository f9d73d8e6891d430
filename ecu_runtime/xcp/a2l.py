"""ASAP2 1.71 (A2L) description of the XCP slave, generated from the calibration layout.

One CHARACTERISTIC per calibration parameter, named by its dotted path (``references.open_loop_lambda``),
at its layout address, with its type (RECORD_LAYOUT), limits and unit (COMPU_METHOD; string choices
as a verbal table); one MEASUREMENT per registered measurement signal; MOD_PAR with the EPK and the
calibration segment (working page 0, reference page 1, CRC32 checksum); IF_DATA XCP with the
protocol layer, dynamic DAQ with its event channels and XCP on CAN (identifiers, bit rate). The
A2ML block declares the part of the standard XCP grammar these IF_DATA sections use, so a tool
(and the tests' independent parser) can check them.

Text is ASCII: Greek letters are spelled out (``λ`` → ``lambda``), since A2L tools disagree on
encodings.
"""

from __future__ import annotations

import unicodedata
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from ecu_runtime.xcp.constants import MAX_BS, MAX_CHECKSUM_BLOCK, MAX_CTO, MAX_DTO
from ecu_runtime.xcp.daq import MAX_DAQ_LISTS, MAX_ODT_ENTRY_SIZE
from ecu_runtime.xcp.layout import Axis, CalibrationLayout, Parameter, PointField, ScalarType
from ecu_runtime.xcp.measurements import Measurement, MeasurementRegistry
from ecu_runtime.xcp.memory import INFO_BASE
from ecu_runtime.xcp.protocol import DEFAULT_EVENTS, EVENT_TIME_UNIT_1MS, EventChannel, SlaveIdentity

ASAP2_VERSION = (1, 71)
REAL_FORMAT = "%16.9"
"""Width and precision (ASAP2 ``%w.p``) of a real: 9 decimals show a float64 calibration value such as
the λ sensor's 5e-4 variance, 16 columns a speed in rpm with them."""
CODE_FORMAT = "%3.0"
"""A choice code (0..255) shown by a verbal table."""
COMMAND_TIMEOUT_MS = 2000
"""T1/T2: a write that redesigns the gains is answered after the design (~50 ms) and the next poll."""


@dataclass(frozen=True)
class CanSettings:
    """XCP on CAN identifiers and the bus bit rate, as the A2L announces them."""

    master_id: int = 0x7E0
    slave_id: int = 0x7E1
    bitrate: int = 500_000


_SPELLED = {
    "MULTIPLICATION SIGN": "x",
    "PLUS-MINUS SIGN": "+/-",
    "SUPERSCRIPT TWO": "^2",
    "COMBINING CIRCUMFLEX ACCENT": "_hat",
    "EN DASH": "-",
    "EM DASH": "-",
    "MINUS SIGN": "-",
    "GREATER-THAN OR EQUAL TO": ">=",
    "LESS-THAN OR EQUAL TO": "<=",
    "MIDDLE DOT": "*",
    "MODIFIER LETTER CAPITAL T": "'",
}


def ascii_text(text: str) -> str:
    """``text`` in ASCII for an A2L string: Greek letters by name, quotes and backslashes escaped."""
    out = []
    for char in text:
        if char.isascii():
            out.append({'"': '\\"', "\\": "\\\\"}.get(char, char))
            continue
        name = unicodedata.name(char, "")
        if name.startswith("GREEK SMALL LETTER "):
            out.append(name.removeprefix("GREEK SMALL LETTER ").lower())
        elif name.startswith("GREEK CAPITAL LETTER "):
            out.append(name.removeprefix("GREEK CAPITAL LETTER ").title())
        else:
            out.append(_SPELLED.get(name, "?"))
    return "".join(out)


def _number(value: float) -> str:
    if isinstance(value, int) or (float(value).is_integer() and abs(value) < 1e15):
        return str(int(value))
    return repr(float(value))


def _unit_id(unit: str) -> str:
    spelled = {"": "none", "-": "dimensionless", "%": "percent"}.get(unit)
    if spelled is None:
        spelled = unit.replace("/", "_per_").replace("^", "_pow_")
    return "CM_" + "".join(c if c.isalnum() or c == "_" else "_" for c in spelled)


def _record_layout_id(dtype: ScalarType) -> str:
    return f"RL_{dtype.a2l_name}"


def _axis_layout_id(dtype: ScalarType) -> str:
    return f"RL_AXIS_{dtype.a2l_name}"


def _choices_id(name: str) -> str:
    return f"VT_{name}"


def _block(keyword: str, header: str, body: Iterable[str], indent: int) -> list[str]:
    pad = "  " * indent
    lines = [f"{pad}/begin {keyword} {header}".rstrip()]
    lines.extend(f"{pad}  {line}" for line in body)
    lines.append(f"{pad}/end {keyword}")
    return lines


def generate_a2l(
    layout: CalibrationLayout,
    registry: MeasurementRegistry,
    identity: SlaveIdentity,
    can: CanSettings = CanSettings(),
    events: Sequence[EventChannel] = DEFAULT_EVENTS,
) -> str:
    """The A2L text for this layout, measurement list and transport."""
    body: list[str] = []
    body += _A2ML.strip("\n").splitlines()
    body += _mod_common()
    body += _interface(can, events)
    body += _mod_par(layout, registry, identity)
    body += _record_layouts(layout, registry)
    body += _conversions(layout, registry)
    body += _characteristics(layout)
    for measurement in registry.measurements:
        body += _measurement(measurement)
    body += _groups(layout, registry)
    module = _block("MODULE", f'ecu_runtime "ecu-runtime {identity.mc2_name}"', body, 1)
    header = _block("HEADER", '"Generated from the calibration schema by ecu-runtime a2l"',
                    [f'VERSION "{identity.mc2_name}"'], 1)  # fmt: skip
    project = _block("PROJECT", 'ecu_runtime "Lean-burn flex-fuel engine controller runtime"', [], 0)
    lines = [
        f"ASAP2_VERSION {ASAP2_VERSION[0]} {ASAP2_VERSION[1]}",
        project[0],
        *header,
        *module,
        project[-1],
    ]
    return "\n".join(lines) + "\n"


def _mod_common() -> list[str]:
    return _block(
        "MOD_COMMON",
        '""',
        [
            "BYTE_ORDER MSB_LAST",
            "ALIGNMENT_BYTE 1",
            "ALIGNMENT_WORD 2",
            "ALIGNMENT_LONG 4",
            "ALIGNMENT_FLOAT32_IEEE 4",
            "ALIGNMENT_FLOAT64_IEEE 8",
        ],
        0,
    )


def _interface(can: CanSettings, events: Sequence[EventChannel]) -> list[str]:
    optional = [
        "GET_COMM_MODE_INFO", "GET_ID", "GET_SEED", "UNLOCK", "SET_MTA", "UPLOAD", "SHORT_UPLOAD",
        "BUILD_CHECKSUM", "DOWNLOAD_NEXT", "SHORT_DOWNLOAD", "COPY_CAL_PAGE", "GET_DAQ_PROCESSOR_INFO",
        "GET_DAQ_RESOLUTION_INFO", "GET_DAQ_EVENT_INFO", "FREE_DAQ", "ALLOC_DAQ", "ALLOC_ODT",
        "ALLOC_ODT_ENTRY",
    ]  # fmt: skip
    protocol = [
        f"0x0100 {COMMAND_TIMEOUT_MS} {COMMAND_TIMEOUT_MS} 0 0 0 0 0",
        f"{MAX_CTO} {MAX_DTO} BYTE_ORDER_MSB_LAST ADDRESS_GRANULARITY_BYTE",
        *(f"OPTIONAL_CMD {command}" for command in optional),
        f"COMMUNICATION_MODE_SUPPORTED BLOCK SLAVE MASTER {MAX_BS} 0",
    ]
    event_blocks: list[str] = []
    for number, event in enumerate(events):
        fields = f"{number} DAQ 0xFF {event.cycle_ms} {EVENT_TIME_UNIT_1MS} {event.priority}"
        event_blocks += _block("EVENT", f'"{event.name}" "{event.short_name}" {fields}', [], 0)
    daq = [
        f"DYNAMIC {MAX_DAQ_LISTS} {len(events)} 0 OPTIMISATION_TYPE_DEFAULT ADDRESS_EXTENSION_FREE",
        f"IDENTIFICATION_FIELD_TYPE_ABSOLUTE GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE {MAX_ODT_ENTRY_SIZE}",
        "NO_OVERLOAD_INDICATION",
        "PRESCALER_SUPPORTED",
        *_block("TIMESTAMP_SUPPORTED", "", ["1 SIZE_DWORD UNIT_1US"], 0),
        *event_blocks,
    ]
    xcp_on_can = [
        "0x0100",
        f"CAN_ID_MASTER 0x{can.master_id:X}",
        f"CAN_ID_SLAVE 0x{can.slave_id:X}",
        f"BAUDRATE {can.bitrate}",
    ]
    body = [
        *_block("PROTOCOL_LAYER", "", protocol, 0),
        *_block("DAQ", "", daq, 0),
        *_block("XCP_ON_CAN", "", xcp_on_can, 0),
    ]
    return _block("IF_DATA", "XCP", body, 0)


def _mod_par(layout: CalibrationLayout, registry: MeasurementRegistry, identity: SlaveIdentity) -> list[str]:
    pages = [
        *_block("CHECKSUM", f"XCP_CRC_32 MAX_BLOCK_SIZE 0x{MAX_CHECKSUM_BLOCK:X}", [], 0),
        *_block("PAGE", "0 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE XCP_WRITE_ACCESS_DONT_CARE", [], 0),
        *_block(
            "PAGE", "1 ECU_ACCESS_DONT_CARE XCP_READ_ACCESS_DONT_CARE XCP_WRITE_ACCESS_NOT_ALLOWED", [], 0
        ),
    ]
    segment = _block("IF_DATA", "XCP", _block("SEGMENT", "0 2 0 0 0", pages, 0), 0)
    calibration = _block(
        "MEMORY_SEGMENT",
        'calibration "Calibration parameters: page 0 working (used by the runtime), page 1 reference"',
        [f"DATA RAM INTERN 0x{layout.base:X} 0x{layout.size:X} -1 -1 -1 -1 -1", *segment],
        0,
    )
    measurements = _block(
        "MEMORY_SEGMENT",
        'measurements "Measurement signals (read-only)"',
        [f"VARIABLES RAM INTERN 0x{registry.base:X} 0x{registry.end - registry.base:X} -1 -1 -1 -1 -1"],
        0,
    )
    body = [
        f'VERSION "{identity.mc2_name}"',
        f"ADDR_EPK 0x{INFO_BASE:X}",
        f'EPK "{identity.epk}"',
        'SUPPLIER "ecu-runtime"',
        'ECU "ecu-runtime"',
        *calibration,
        *measurements,
    ]
    return _block("MOD_PAR", '"ecu-runtime XCP on CAN slave"', body, 0)


def _record_layouts(layout: CalibrationLayout, registry: MeasurementRegistry) -> list[str]:
    types = {p.dtype.a2l_name: p.dtype for p in layout.parameters}
    lines: list[str] = []
    for name in sorted(types):
        lines += _block(
            "RECORD_LAYOUT", f"{_record_layout_id(types[name])} FNC_VALUES 1 {name} ROW_DIR DIRECT", [], 0
        )
    for dtype in sorted({a.parameter.dtype for a in layout.axes.values()}, key=lambda t: t.a2l_name):
        lines += _block(
            "RECORD_LAYOUT", _axis_layout_id(dtype), [f"AXIS_PTS_X 1 {dtype.a2l_name} INDEX_INCR DIRECT"], 0
        )
    return lines


def _conversions(layout: CalibrationLayout, registry: MeasurementRegistry) -> list[str]:
    units = sorted({p.unit for p in layout.parameters if not p.choices} | {
        m.unit for m in registry.measurements if not m.choices})  # fmt: skip
    lines: list[str] = []
    for unit in units:
        lines += _block(
            "COMPU_METHOD", f'{_unit_id(unit)} "" IDENTICAL "{REAL_FORMAT}" "{ascii_text(unit)}"', [], 0
        )
    tables = [(p.path, p.choices) for p in layout.parameters if p.choices]
    tables += [(m.name, m.choices) for m in registry.measurements if m.choices]
    for name, choices in tables:
        lines += _block(
            "COMPU_METHOD",
            f'CM_{name} "" TAB_VERB "{CODE_FORMAT}" ""',
            [f"COMPU_TAB_REF {_choices_id(name)}"],
            0,
        )
        pairs = " ".join(f'{code} "{ascii_text(str(value))}"' for code, value in enumerate(choices))
        lines += _block("COMPU_VTAB", f'{_choices_id(name)} "" TAB_VERB {len(choices)}', [pairs], 0)
    return lines


def _conversion_of(name: str, unit: str, choices: Sequence[object]) -> str:
    return f"CM_{name}" if choices else _unit_id(unit)


def _characteristics(layout: CalibrationLayout) -> list[str]:
    """Every parameter as a VALUE, VAL_BLK or CURVE, or as the AXIS_PTS it is; every field of a list
    of reference points as one CURVE or MAP over the point index."""
    curves = {curve.values.path: curve for curve in layout.curves}
    maps = {m.values.path: m for m in layout.maps}
    axes = layout.axes
    point_fields = {f.first.path: f for f in layout.point_fields}
    members = {p.path for f in point_fields.values() for p in f.members}
    lines: list[str] = []
    for p in layout.parameters:
        if p.path in axes:
            lines += _axis_pts(axes[p.path])
        elif p.path in point_fields:
            lines += _point_field(point_fields[p.path])
        elif p.path in maps:
            axes_descr = _com_axis(maps[p.path].x) + _com_axis(maps[p.path].y)
            lines += _characteristic(p.path, p, "MAP", p.description, axes_descr)
        elif p.path not in members:
            curve = curves.get(p.path)
            if curve is None:
                lines += _characteristic(p.path, p, "VAL_BLK" if p.shape else "VALUE", p.description, [])
                continue
            note = f" Over {curve.axis.parameter.path}: value i holds from axis point i up to point i + 1."
            lines += _characteristic(p.path, p, "CURVE", p.description + note, _com_axis(curve.axis))
    return lines


def object_names(layout: CalibrationLayout) -> list[str]:
    """The A2L object of each parameter, in layout order, once each (a point field names all its points)."""
    grouped = {p.path: f.name for f in layout.point_fields for p in f.members}
    return list(dict.fromkeys(grouped.get(p.path, p.path) for p in layout.parameters))


def _characteristic(name: str, p: Parameter, kind: str, description: str, axes: list[str]) -> list[str]:
    header = (
        f'{name} "{ascii_text(description)}" {kind} 0x{p.address:X} {_record_layout_id(p.dtype)} 0 '
        f"{_conversion_of(p.path, p.unit, p.choices)} {_number(p.lower)} {_number(p.upper)}"
    )
    extra = list(axes)
    if kind == "VAL_BLK":
        extra.append("MATRIX_DIM " + " ".join(str(n) for n in p.shape))
    if p.unit and not p.choices:
        extra.append(f'PHYS_UNIT "{ascii_text(p.unit)}"')
    if p.read_only_reason:
        extra.append("READ_ONLY")
    return _block("CHARACTERISTIC", header, extra, 0)


def _point_field(field: PointField) -> list[str]:
    """A CURVE over the point index, or a MAP over the field's axis (x, stored fastest) and the point."""
    first = field.first
    points = len(field.members)
    by_point = _block(
        "AXIS_DESCR",
        f"FIX_AXIS NO_INPUT_QUANTITY NO_COMPU_METHOD {points} 0 {points - 1}",
        [f"FIX_AXIS_PAR_DIST 0 1 {points}"],
        0,
    )
    description = f"{first.description} One entry per reference point ({field.name.rsplit('.', 1)[0]}[i])."
    if field.axis is None:
        return _characteristic(field.name, first, "CURVE", description, by_point)
    return _characteristic(field.name, first, "MAP", description, _com_axis(field.axis) + by_point)


def _com_axis(axis: Axis) -> list[str]:
    p = axis.parameter
    return _block(
        "AXIS_DESCR",
        f"COM_AXIS NO_INPUT_QUANTITY {_unit_id(p.unit)} {axis.points} {_number(_axis_lower(axis))} "
        f"{_number(p.upper)}",
        [f"AXIS_PTS_REF {p.path}"],
        0,
    )


def _axis_lower(axis: Axis) -> float:
    """An axis from the implied 0 has 0 among its points, whatever the schema's bound on the others."""
    return min(axis.parameter.lower, 0.0) if axis.from_zero else axis.parameter.lower


def _axis_pts(axis: Axis) -> list[str]:
    p = axis.parameter
    description = p.description
    if axis.from_zero:
        description += " The first point is the implied 0 and takes no other value."
    header = (
        f'{p.path} "{ascii_text(description)}" 0x{axis.address:X} NO_INPUT_QUANTITY '
        f"{_axis_layout_id(p.dtype)} 0 {_unit_id(p.unit)} {axis.points} "
        f"{_number(_axis_lower(axis))} {_number(p.upper)}"
    )
    extra = [f'PHYS_UNIT "{ascii_text(p.unit)}"'] if p.unit else []
    return _block("AXIS_PTS", header, extra, 0)


def _measurement(m: Measurement) -> list[str]:
    resolution = 0 if m.choices or m.dtype.a2l_name != "FLOAT32_IEEE" else 1
    conversion = _conversion_of(m.name, m.unit, m.choices)
    header = (
        f'{m.name} "{ascii_text(m.description)}" {m.dtype.a2l_name} {conversion} '
        f"{resolution} 0 {_number(m.lower)} {_number(m.upper)}"
    )
    extra = [f"ECU_ADDRESS 0x{m.address:X}"]
    if m.unit and not m.choices:
        extra.append(f'PHYS_UNIT "{ascii_text(m.unit)}"')
    return _block("MEASUREMENT", header, extra, 0)


def _groups(layout: CalibrationLayout, registry: MeasurementRegistry) -> list[str]:
    lines: list[str] = []
    sections: dict[str, list[str]] = {}
    for name in object_names(layout):
        sections.setdefault(name.split(".")[0], []).append(name)
    for section, paths in sections.items():
        lines += _block("GROUP", f'{section} "Calibration section [{section}]"',
                        _block("REF_CHARACTERISTIC", "", paths, 0), 0)  # fmt: skip
    prefixes: dict[str, list[str]] = {}
    for m in registry.measurements:
        prefixes.setdefault(m.name.split(".")[0] + "_signals", []).append(m.name)
    for group, names in prefixes.items():
        lines += _block("GROUP", f'{group} "Measurement signals"', _block("REF_MEASUREMENT", "", names, 0), 0)
    return lines


_A2ML = """
/begin A2ML
  /* The subset of the ASAM XCP 1.x IF_DATA grammar that this A2L's IF_DATA sections use. */
  struct Checksum {
    enum {
      "XCP_ADD_11" = 1, "XCP_ADD_12" = 2, "XCP_ADD_14" = 3, "XCP_ADD_22" = 4, "XCP_ADD_24" = 5,
      "XCP_ADD_44" = 6, "XCP_CRC_16" = 7, "XCP_CRC_16_CITT" = 8, "XCP_CRC_32" = 9, "XCP_USER_DEFINED" = 255
    };
    taggedstruct {
      "MAX_BLOCK_SIZE" ulong;
      "EXTERNAL_FUNCTION" char[256];
    };
  };
  struct Page {
    uchar;
    enum {
      "ECU_ACCESS_NOT_ALLOWED" = 0, "ECU_ACCESS_WITHOUT_XCP_ONLY" = 1,
      "ECU_ACCESS_WITH_XCP_ONLY" = 2, "ECU_ACCESS_DONT_CARE" = 3
    };
    enum {
      "XCP_READ_ACCESS_NOT_ALLOWED" = 0, "XCP_READ_ACCESS_WITHOUT_ECU_ONLY" = 1,
      "XCP_READ_ACCESS_WITH_ECU_ONLY" = 2, "XCP_READ_ACCESS_DONT_CARE" = 3
    };
    enum {
      "XCP_WRITE_ACCESS_NOT_ALLOWED" = 0, "XCP_WRITE_ACCESS_WITHOUT_ECU_ONLY" = 1,
      "XCP_WRITE_ACCESS_WITH_ECU_ONLY" = 2, "XCP_WRITE_ACCESS_DONT_CARE" = 3
    };
    taggedstruct {
      "INIT_SEGMENT" uchar;
    };
  };
  struct Segment {
    uchar;
    uchar;
    uchar;
    uchar;
    uchar;
    taggedstruct {
      block "CHECKSUM" struct Checksum;
      (block "PAGE" struct Page)*;
    };
  };
  struct Protocol_Layer {
    uint;
    uint;
    uint;
    uint;
    uint;
    uint;
    uint;
    uint;
    uchar;
    uint;
    enum { "BYTE_ORDER_MSB_LAST" = 0, "BYTE_ORDER_MSB_FIRST" = 1 };
    enum { "ADDRESS_GRANULARITY_BYTE" = 1, "ADDRESS_GRANULARITY_WORD" = 2, "ADDRESS_GRANULARITY_DWORD" = 4 };
    taggedstruct {
      ("OPTIONAL_CMD" enum {
        "GET_COMM_MODE_INFO" = 251, "GET_ID" = 250, "SET_REQUEST" = 249, "GET_SEED" = 248, "UNLOCK" = 247,
        "SET_MTA" = 246, "UPLOAD" = 245, "SHORT_UPLOAD" = 244, "BUILD_CHECKSUM" = 243,
        "TRANSPORT_LAYER_CMD" = 242, "USER_CMD" = 241, "DOWNLOAD" = 240, "DOWNLOAD_NEXT" = 239,
        "DOWNLOAD_MAX" = 238, "SHORT_DOWNLOAD" = 237, "MODIFY_BITS" = 236, "SET_CAL_PAGE" = 235,
        "GET_CAL_PAGE" = 234, "GET_PAG_PROCESSOR_INFO" = 233, "GET_SEGMENT_INFO" = 232,
        "GET_PAGE_INFO" = 231, "SET_SEGMENT_MODE" = 230, "GET_SEGMENT_MODE" = 229, "COPY_CAL_PAGE" = 228,
        "CLEAR_DAQ_LIST" = 227, "SET_DAQ_PTR" = 226, "WRITE_DAQ" = 225, "SET_DAQ_LIST_MODE" = 224,
        "GET_DAQ_LIST_MODE" = 223, "START_STOP_DAQ_LIST" = 222, "START_STOP_SYNCH" = 221,
        "GET_DAQ_CLOCK" = 220, "READ_DAQ" = 219, "GET_DAQ_PROCESSOR_INFO" = 218,
        "GET_DAQ_RESOLUTION_INFO" = 217, "GET_DAQ_LIST_INFO" = 216, "GET_DAQ_EVENT_INFO" = 215,
        "FREE_DAQ" = 214, "ALLOC_DAQ" = 213, "ALLOC_ODT" = 212, "ALLOC_ODT_ENTRY" = 211
      })*;
      "COMMUNICATION_MODE_SUPPORTED" taggedunion {
        "BLOCK" taggedstruct {
          "SLAVE";
          "MASTER" struct {
            uchar;
            uchar;
          };
        };
        "INTERLEAVED" uchar;
      };
      "SEED_AND_KEY_EXTERNAL_FUNCTION" char[256];
    };
  };
  struct Event {
    char[101];
    char[9];
    uint;
    enum { "DAQ" = 1, "STIM" = 2, "DAQ_STIM" = 3 };
    uchar;
    uchar;
    uchar;
    uchar;
  };
  struct Daq {
    enum { "STATIC" = 0, "DYNAMIC" = 1 };
    uint;
    uint;
    uchar;
    enum {
      "OPTIMISATION_TYPE_DEFAULT" = 0, "OPTIMISATION_TYPE_ODT_TYPE_16" = 1,
      "OPTIMISATION_TYPE_ODT_TYPE_32" = 2, "OPTIMISATION_TYPE_ODT_TYPE_64" = 3,
      "OPTIMISATION_TYPE_ODT_TYPE_ALIGNMENT" = 4, "OPTIMISATION_TYPE_MAX_ENTRY_SIZE" = 5
    };
    enum {
      "ADDRESS_EXTENSION_FREE" = 0, "ADDRESS_EXTENSION_ODT" = 1, "ADDRESS_EXTENSION_DAQ" = 3
    };
    enum {
      "IDENTIFICATION_FIELD_TYPE_ABSOLUTE" = 0, "IDENTIFICATION_FIELD_TYPE_RELATIVE_BYTE" = 1,
      "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD" = 2, "IDENTIFICATION_FIELD_TYPE_RELATIVE_WORD_ALIGNED" = 3
    };
    enum {
      "GRANULARITY_ODT_ENTRY_SIZE_DAQ_BYTE" = 1, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_WORD" = 2,
      "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DWORD" = 4, "GRANULARITY_ODT_ENTRY_SIZE_DAQ_DLONG" = 8
    };
    uchar;
    enum { "NO_OVERLOAD_INDICATION" = 0, "OVERLOAD_INDICATION_PID" = 1, "OVERLOAD_INDICATION_EVENT" = 2 };
    taggedstruct {
      "PRESCALER_SUPPORTED";
      block "TIMESTAMP_SUPPORTED" struct {
        uint;
        enum { "NO_TIME_STAMP" = 0, "SIZE_BYTE" = 1, "SIZE_WORD" = 2, "SIZE_DWORD" = 4 };
        enum {
          "UNIT_1NS" = 0, "UNIT_10NS" = 1, "UNIT_100NS" = 2, "UNIT_1US" = 3, "UNIT_10US" = 4,
          "UNIT_100US" = 5, "UNIT_1MS" = 6, "UNIT_10MS" = 7, "UNIT_100MS" = 8, "UNIT_1S" = 9
        };
        taggedstruct {
          "TIMESTAMP_FIXED";
        };
      };
      (block "EVENT" struct Event)*;
    };
  };
  struct Can_Parameters {
    uint;
    taggedstruct {
      "CAN_ID_BROADCAST" ulong;
      "CAN_ID_MASTER" ulong;
      "CAN_ID_SLAVE" ulong;
      "BAUDRATE" ulong;
    };
  };
  taggedstruct Common_Parameters {
    block "PROTOCOL_LAYER" struct Protocol_Layer;
    block "SEGMENT" struct Segment;
    block "DAQ" struct Daq;
  };
  block "IF_DATA" taggedunion if_data {
    "XCP" struct {
      taggedstruct Common_Parameters;
      taggedstruct {
        block "XCP_ON_CAN" struct Can_Parameters;
      };
    };
  };
/end A2ML
"""
