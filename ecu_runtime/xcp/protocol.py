"""The XCP slave protocol layer, independent of the transport: CTO in, response packets out.

``handle(cto)`` answers one command packet with the packets to send (none, one, or several in slave
block mode); ``completions()`` returns the answers of deferred commands whose work has finished;
``on_event(channel, now_s)`` returns the DTOs of the DAQ lists on that event channel. Each call does
a bounded amount of work: at most one UPLOAD block (255 bytes), one checksum over at most
``MAX_CHECKSUM_BLOCK`` bytes, one DAQ event. Validation, gain design and persistence of a write
run on the calibration service's worker, so the DOWNLOAD that completes a write is answered by a
later ``completions()`` call; until then other commands get ERR_CMD_BUSY.

Session rules (ASAM XCP 1.x): a disconnected slave answers CONNECT only. CONNECT locks calibration
(CAL/PAG) and DAQ; GET_SEED/UNLOCK unlocks one resource per seed; a wrong key answers
ERR_ACCESS_LOCKED and disconnects. Classic CAN: MAX_CTO = MAX_DTO = 8, a longer frame is answered
ERR_CMD_SYNTAX (pyxcp sends SHORT_DOWNLOAD as 12 bytes; DOWNLOAD is the way to write). Answers are
not padded.

Writes (DOWNLOAD, and DOWNLOAD + DOWNLOAD_NEXT in master block mode) collect bytes into a staging
run at the MTA; when a write is due for an answer and covers whole parameters, the parameters whose
bytes changed go to the calibration service as one atomic change. A write that ends inside a
parameter is kept and completed by the next contiguous DOWNLOAD (masters split an 8-byte value into
6 + 2 bytes; pyxcp's ``push`` does even that as DOWNLOAD(block, 6) + DOWNLOAD(2)), any other
command in between discards it. Several parameters change atomically when one DOWNLOAD block
(up to 255 bytes) spans them, or with COPY_CAL_PAGE from the reference page.

A refused command's reason (the detail of its ERR packet: the model's lines, the gain design's,
read-only) is kept for the session and answered by USER_CMD sub-command ``USER_LAST_REFUSAL``, five
bytes a frame, so a master can print why and not only the error code (docs/xcp.md).
"""

from __future__ import annotations

import hashlib
import logging
import struct
import zlib
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from dataclasses import dataclass, field

from ecu_runtime.xcp.calibration_service import CalibrationService, ChangeOutcome
from ecu_runtime.xcp.constants import (
    CHECKSUM_CRC_32,
    DOWNLOAD_BYTES_PER_FRAME,
    DRIVER_VERSION,
    GET_ID_ASAM_MC2,
    GET_ID_ASCII,
    MAX_BS,
    MAX_CHECKSUM_BLOCK,
    MAX_CTO,
    MAX_DTO,
    PID_RES,
    PROTOCOL_LAYER_VERSION,
    TRANSPORT_LAYER_VERSION,
    UPLOAD_BYTES_PER_FRAME,
    Cmd,
    Err,
    Resource,
    XcpError,
)
from ecu_runtime.xcp.daq import (
    MAX_DAQ_LISTS,
    MAX_ODT_ENTRY_SIZE,
    TIMESTAMP_SIZE,
    DaqEngine,
)
from ecu_runtime.xcp.layout import CalibrationLayout, ValueEncodingError
from ecu_runtime.xcp.measurements import MeasurementRegistry
from ecu_runtime.xcp.memory import PAGES, REFERENCE_PAGE, WORKING_PAGE, InfoArea, MemoryMap, Region
from ecu_runtime.xcp.security import BackoffError, NoSecretError, SeedKeyGuard

log = logging.getLogger(__name__)

GET_ID_ASAM_MC2_FILE = 2
"""GET_ID type 2: the A2L file name with extension (the slave knows no path)."""

PAGE_MODE_ECU = 0x01
PAGE_MODE_XCP = 0x02
PAGE_MODE_ALL = 0x80
CALIBRATION_SEGMENT = 0

USER_CMD = 0xF1
"""ASAM XCP's USER_CMD, the command left to the slave's vendor (pyxcp's ``userCmd``)."""
USER_LAST_REFUSAL = 0x01
"""USER_CMD sub-command: the reason of the last refused command, as text (docs/xcp.md)."""
REFUSAL_BYTES_PER_FRAME = MAX_CTO - 3
MAX_REFUSAL_BYTES = 2048
"""The reason kept is cut to this many bytes of UTF-8: a bounded answer, 410 frames at most."""

CAL_PAG_COMMANDS = frozenset(
    {
        Cmd.DOWNLOAD,
        Cmd.DOWNLOAD_NEXT,
        Cmd.SHORT_DOWNLOAD,
        Cmd.SET_CAL_PAGE,
        Cmd.GET_CAL_PAGE,
        Cmd.COPY_CAL_PAGE,
        USER_CMD,
    }
)
DAQ_COMMANDS = frozenset(
    {
        Cmd.SET_DAQ_PTR,
        Cmd.WRITE_DAQ,
        Cmd.SET_DAQ_LIST_MODE,
        Cmd.START_STOP_DAQ_LIST,
        Cmd.START_STOP_SYNCH,
        Cmd.GET_DAQ_PROCESSOR_INFO,
        Cmd.GET_DAQ_RESOLUTION_INFO,
        Cmd.GET_DAQ_EVENT_INFO,
        Cmd.FREE_DAQ,
        Cmd.ALLOC_DAQ,
        Cmd.ALLOC_ODT,
        Cmd.ALLOC_ODT_ENTRY,
    }
)
PROTECTED = Resource.CAL_PAG | Resource.DAQ
PACKET_LENGTHS = {
    Cmd.GET_ID: 2,
    Cmd.GET_SEED: 3,
    Cmd.UNLOCK: 2,
    Cmd.SET_MTA: 8,
    Cmd.UPLOAD: 2,
    Cmd.SHORT_UPLOAD: 8,
    Cmd.BUILD_CHECKSUM: 8,
    Cmd.DOWNLOAD: 2,
    Cmd.DOWNLOAD_NEXT: 2,
    Cmd.SET_CAL_PAGE: 4,
    Cmd.GET_CAL_PAGE: 3,
    Cmd.COPY_CAL_PAGE: 5,
    Cmd.SET_DAQ_PTR: 6,
    Cmd.WRITE_DAQ: 8,
    Cmd.SET_DAQ_LIST_MODE: 8,
    Cmd.START_STOP_DAQ_LIST: 4,
    Cmd.START_STOP_SYNCH: 2,
    Cmd.GET_DAQ_EVENT_INFO: 4,
    Cmd.ALLOC_DAQ: 4,
    Cmd.ALLOC_ODT: 5,
    Cmd.ALLOC_ODT_ENTRY: 6,
    USER_CMD: 2,
}
"""Bytes of each command's packet as the standard lays it out (data bytes not counted): a shorter
one is ERR_CMD_SYNTAX, never read as if zero-padded. Commands of one byte are not listed; CONNECT
without its mode byte is taken as mode 0."""

EVENT_TIME_UNIT_1MS = 6
DAQ_TIMESTAMP_UNIT_1US = 3
EVENT_CONSISTENCY_DAQ = 0x40
EVENT_SUPPORTS_DAQ = 0x04
DAQ_PROPERTIES = 0x01 | 0x02 | 0x10  # dynamic configuration, prescaler, timestamps
RESOURCE_SUPPORT = Resource.CAL_PAG | Resource.DAQ
COMM_MODE_BASIC = 0x80 | 0x40  # GET_COMM_MODE_INFO available, slave block mode; Intel, byte granularity
COMM_MODE_OPTIONAL = 0x01  # master block mode
SESSION_DAQ_RUNNING = 0x40


@dataclass(frozen=True)
class EventChannel:
    """A DAQ event channel; ``cycle_ms`` 0 means not periodic (fires when its task says so)."""

    name: str
    short_name: str
    """At most 8 characters (A2L EVENT)."""
    cycle_ms: int
    priority: int


EVENT_STEP = 0
EVENT_KNOCK = 1
DEFAULT_EVENTS = (
    EventChannel("task_25ms", "T25MS", 25, 0),
    EventChannel("knock_cycle", "KNOCK", 0, 1),
)
"""Channel 0 fires after each 25 ms AFR step, channel 1 after each knock-detection cycle."""


@dataclass(frozen=True)
class SlaveIdentity:
    """What GET_ID and the EPK tell a master: the A2L that describes this memory image."""

    mc2_name: str
    ascii_text: str
    epk: str


def slave_identity(layout: CalibrationLayout, registry: MeasurementRegistry) -> SlaveIdentity:
    """Names that change exactly when the memory image does (layout or measurement list)."""
    measurements = ";".join(f"{m.name}@{m.address:x}:{m.dtype.a2l_name}" for m in registry.measurements)
    digest = hashlib.sha256((layout.digest() + measurements).encode()).hexdigest()[:8]
    name = f"ecu_runtime_{digest}"
    return SlaveIdentity(mc2_name=name, ascii_text=f"ecu-runtime XCP on CAN slave {name}", epk=name)


@dataclass
class _Staging:
    """Bytes written since the last complete write, contiguous from ``start``."""

    start: int
    data: bytearray = field(default_factory=bytearray)

    @property
    def end(self) -> int:
        return self.start + len(self.data)


@dataclass
class _Seed:
    resource: Resource
    seed: bytes
    unsent: bytes
    key: bytearray = field(default_factory=bytearray)
    key_length: int | None = None


Handler = Callable[[bytes], list[bytes]]


def _ok(*payload: int) -> list[bytes]:
    return [bytes((PID_RES, *payload))]


def _u16(cto: bytes, offset: int) -> int:
    return int.from_bytes(cto[offset : offset + 2], "little")


def _u32(cto: bytes, offset: int) -> int:
    return int.from_bytes(cto[offset : offset + 4], "little")


class XcpSlave:
    """One XCP session at a time over calibration ``service`` and measurement ``registry``."""

    def __init__(
        self,
        layout: CalibrationLayout,
        service: CalibrationService,
        registry: MeasurementRegistry,
        guard: SeedKeyGuard,
        events: Sequence[EventChannel] = DEFAULT_EVENTS,
        peer: str = "xcp",
    ) -> None:
        self.layout = layout
        self.service = service
        self.registry = registry
        self.guard = guard
        self.events = tuple(events)
        self.peer = peer
        self.identity = slave_identity(layout, registry)
        strings = {
            "epk": self.identity.epk,
            "ascii": self.identity.ascii_text,
            "mc2": self.identity.mc2_name,
            "mc2_file": self.identity.mc2_name + ".a2l",
        }
        strings.update({f"event{i}": event.name for i, event in enumerate(self.events)})
        self.info = InfoArea(strings)
        self.memory = MemoryMap(layout, service.page_calibration, registry, self.info)
        self.daq = DaqEngine(len(self.events), lambda address, n: self.memory.region(address, n) is not None)
        self.connected = False
        self.protection = PROTECTED
        self.session = 0
        self.xcp_page = WORKING_PAGE
        self.mta = 0
        self.oversize_frames = 0
        self._seed: _Seed | None = None
        self._staging: _Staging | None = None
        self._block_remaining = 0
        self._pending: Future[ChangeOutcome] | None = None
        self.last_refusal = b""
        """The reason of the last command this session refused (UTF-8), for USER_CMD last refusal."""
        self.completion_listener: Callable[[], None] | None = None
        """Called (from the calibration worker) when a deferred command has finished, so the
        transport can answer at once instead of at its next poll."""
        self._handlers: dict[int, Handler] = {
            Cmd.CONNECT: self._connect,
            Cmd.DISCONNECT: self._disconnect,
            Cmd.GET_STATUS: self._get_status,
            Cmd.SYNCH: self._synch,
            Cmd.GET_COMM_MODE_INFO: self._get_comm_mode_info,
            Cmd.GET_ID: self._get_id,
            Cmd.GET_SEED: self._get_seed,
            Cmd.UNLOCK: self._unlock,
            Cmd.SET_MTA: self._set_mta,
            Cmd.UPLOAD: self._upload,
            Cmd.SHORT_UPLOAD: self._short_upload,
            Cmd.BUILD_CHECKSUM: self._build_checksum,
            Cmd.DOWNLOAD: self._download,
            Cmd.DOWNLOAD_NEXT: self._download_next,
            Cmd.SHORT_DOWNLOAD: self._short_download,
            Cmd.SET_CAL_PAGE: self._set_cal_page,
            Cmd.GET_CAL_PAGE: self._get_cal_page,
            Cmd.COPY_CAL_PAGE: self._copy_cal_page,
            Cmd.GET_DAQ_PROCESSOR_INFO: self._get_daq_processor_info,
            Cmd.GET_DAQ_RESOLUTION_INFO: self._get_daq_resolution_info,
            Cmd.GET_DAQ_EVENT_INFO: self._get_daq_event_info,
            Cmd.FREE_DAQ: self._free_daq,
            Cmd.ALLOC_DAQ: self._alloc_daq,
            Cmd.ALLOC_ODT: self._alloc_odt,
            Cmd.ALLOC_ODT_ENTRY: self._alloc_odt_entry,
            Cmd.SET_DAQ_PTR: self._set_daq_ptr,
            Cmd.WRITE_DAQ: self._write_daq,
            Cmd.SET_DAQ_LIST_MODE: self._set_daq_list_mode,
            Cmd.START_STOP_DAQ_LIST: self._start_stop_daq_list,
            Cmd.START_STOP_SYNCH: self._start_stop_synch,
            USER_CMD: self._user_cmd,
        }

    @property
    def who(self) -> str:
        return f"{self.peer} session {self.session}"

    @property
    def busy(self) -> bool:
        return self._pending is not None

    def handle(self, cto: bytes) -> list[bytes]:
        """The packets answering one command packet (empty: no answer is due)."""
        refusal = self._refusal(cto)
        if refusal is not None:
            return refusal
        command = cto[0]
        if command not in (Cmd.DOWNLOAD, Cmd.DOWNLOAD_NEXT):
            self._drop_staging(f"command {command:#04x} interrupted it")
        handler = self._handlers.get(command)
        if handler is None:
            return [XcpError(Err.CMD_UNKNOWN).packet()]
        try:
            if len(cto) < PACKET_LENGTHS.get(command, 1):
                raise XcpError(Err.CMD_SYNTAX, f"{len(cto)} bytes, the command has {PACKET_LENGTHS[command]}")
            self._check_unlocked(command)
            return handler(cto)
        except XcpError as exc:
            if command in (Cmd.DOWNLOAD, Cmd.DOWNLOAD_NEXT):
                self._drop_staging(exc.code.name)
            log.debug("%s: command %#04x refused: %s", self.who, command, exc)
            if command != USER_CMD:
                self._keep_refusal(exc.detail)
            return [exc.packet()]
        except (IndexError, struct.error):
            return [XcpError(Err.CMD_SYNTAX, "packet too short").packet()]

    def _refusal(self, cto: bytes) -> list[bytes] | None:
        """The answer to a packet that is not dispatched at all, or None if it is."""
        if not cto:
            return []
        if len(cto) > MAX_CTO:
            self.oversize_frames += 1
            return [XcpError(Err.CMD_SYNTAX).packet()] if self.connected else []
        if not self.connected and cto[0] != Cmd.CONNECT:
            return []
        if self._pending is not None and cto[0] != Cmd.CONNECT:
            return [XcpError(Err.CMD_BUSY).packet()]
        return None

    def completions(self) -> list[bytes]:
        """Answers of deferred commands whose work has finished."""
        if self._pending is None or not self._pending.done():
            return []
        outcome = self._pending.result()
        self._pending = None
        if outcome.accepted:
            return _ok()
        self._keep_refusal(outcome.reason)
        return [XcpError(outcome.error or Err.GENERIC, outcome.reason).packet()]

    def on_event(self, channel: int, now_s: float) -> list[bytes]:
        """DTOs of the DAQ lists on ``channel``; all read from one measurement snapshot."""
        if not self.connected or not self.daq.running:
            return []
        snapshot: bytes | None = None

        def read(address: int, size: int) -> bytes:
            nonlocal snapshot
            if self.memory.region(address, size) is Region.MEASUREMENT and snapshot is None:
                snapshot = self.registry.snapshot()
            return self.memory.read(address, size, self.service.ecu_page, snapshot)

        return self.daq.sample(channel, now_s, read)

    # -- session ---------------------------------------------------------------------------------

    def _connect(self, cto: bytes) -> list[bytes]:
        mode = cto[1] if len(cto) > 1 else 0
        if mode not in (0, 1):
            raise XcpError(Err.OUT_OF_RANGE, f"CONNECT mode {mode}")
        self._reset_session()
        self.connected = True
        self.session += 1
        log.info("%s: connected", self.who)
        return _ok(RESOURCE_SUPPORT, COMM_MODE_BASIC, MAX_CTO, *MAX_DTO.to_bytes(2, "little"),
                   PROTOCOL_LAYER_VERSION, TRANSPORT_LAYER_VERSION)  # fmt: skip

    def _disconnect(self, cto: bytes) -> list[bytes]:
        log.info("%s: disconnected", self.who)
        self._reset_session()
        return _ok()

    def _reset_session(self) -> None:
        self.connected = False
        self.last_refusal = b""
        self.protection = PROTECTED
        self.xcp_page = self.service.ecu_page
        self.mta = 0
        self._seed = None
        self._staging = None
        self._block_remaining = 0
        self._pending = None
        self.daq.free()

    def _get_status(self, cto: bytes) -> list[bytes]:
        session_status = SESSION_DAQ_RUNNING if self.daq.running else 0
        return _ok(session_status, self.protection, 0, 0, 0)

    def _synch(self, cto: bytes) -> list[bytes]:
        return [XcpError(Err.CMD_SYNCH).packet()]

    def _get_comm_mode_info(self, cto: bytes) -> list[bytes]:
        return _ok(0, COMM_MODE_OPTIONAL, 0, MAX_BS, 0, 0, DRIVER_VERSION)

    def _get_id(self, cto: bytes) -> list[bytes]:
        kind = cto[1]
        name = {GET_ID_ASCII: "ascii", GET_ID_ASAM_MC2: "mc2", GET_ID_ASAM_MC2_FILE: "mc2_file"}.get(kind)
        length = 0
        if name is not None:
            self.mta = self.info.address[name]
            length = self.info.length[name]
        return _ok(0, 0, 0, *length.to_bytes(4, "little"))

    def _check_unlocked(self, command: int) -> None:
        if command in CAL_PAG_COMMANDS and self.protection & Resource.CAL_PAG:
            raise XcpError(Err.ACCESS_LOCKED, "calibration is locked")
        if command in DAQ_COMMANDS and self.protection & Resource.DAQ:
            raise XcpError(Err.ACCESS_LOCKED, "DAQ is locked")

    # -- seed & key ------------------------------------------------------------------------------

    def _get_seed(self, cto: bytes) -> list[bytes]:
        mode, resource = cto[1], cto[2]
        if mode == 0:
            if resource not in (Resource.CAL_PAG, Resource.DAQ):
                raise XcpError(Err.OUT_OF_RANGE, f"resource {resource:#04x}: one of CAL/PAG or DAQ")
            if not self.protection & resource:
                return _ok(0)
            try:
                seed = self.guard.new_seed()
            except NoSecretError as exc:
                raise XcpError(Err.ACCESS_DENIED, str(exc)) from None
            except BackoffError as exc:
                raise XcpError(Err.RESOURCE_TEMPORARY_NOT_ACCESSIBLE, str(exc)) from None
            self._seed = _Seed(Resource(resource), seed, seed)
        elif mode != 1:
            raise XcpError(Err.OUT_OF_RANGE, f"GET_SEED mode {mode}")
        elif self._seed is None or not self._seed.unsent:
            raise XcpError(Err.SEQUENCE, "GET_SEED for the remaining part without a seed in progress")
        state = self._seed
        assert state is not None
        part = state.unsent[: MAX_CTO - 2]
        remaining = len(state.unsent)
        state.unsent = state.unsent[len(part) :]
        return _ok(remaining, *part)

    def _unlock(self, cto: bytes) -> list[bytes]:
        state = self._seed
        if state is None or state.unsent:
            raise XcpError(Err.SEQUENCE, "UNLOCK without a complete GET_SEED")
        remaining = cto[1]
        if state.key_length is None:
            state.key_length = remaining
        elif remaining != state.key_length - len(state.key):
            raise XcpError(Err.SEQUENCE, "UNLOCK length does not continue the key")
        part = cto[2 : 2 + min(remaining, MAX_CTO - 2)]
        if len(part) < min(remaining, MAX_CTO - 2):
            raise XcpError(Err.CMD_SYNTAX, "UNLOCK carries fewer key bytes than it announces")
        state.key += part
        if len(state.key) < state.key_length:
            return _ok(self.protection)
        self._seed = None
        if self.guard.check(state.seed, bytes(state.key)):
            self.protection &= ~state.resource
            log.info("%s: %s unlocked", self.who, state.resource.name)
            return _ok(self.protection)
        log.warning(
            "%s: wrong key for %s (%d consecutive failures); disconnecting",
            self.who,
            state.resource.name,
            self.guard.failures,
        )
        self._reset_session()
        return [XcpError(Err.ACCESS_LOCKED, "wrong key").packet()]

    # -- memory access ---------------------------------------------------------------------------

    def _set_mta(self, cto: bytes) -> list[bytes]:
        if cto[3] != 0:
            raise XcpError(Err.OUT_OF_RANGE, "only address extension 0 exists")
        self.mta = _u32(cto, 4)
        return _ok()

    def _upload(self, cto: bytes) -> list[bytes]:
        count = cto[1]
        if count == 0:
            raise XcpError(Err.OUT_OF_RANGE, "UPLOAD of 0 bytes")
        data = self.memory.read(self.mta, count, self.xcp_page)
        self.mta += count
        step = UPLOAD_BYTES_PER_FRAME
        return [bytes((PID_RES,)) + data[i : i + step] for i in range(0, count, step)]

    def _short_upload(self, cto: bytes) -> list[bytes]:
        count, extension, address = cto[1], cto[3], _u32(cto, 4)
        if not 1 <= count <= UPLOAD_BYTES_PER_FRAME:
            raise XcpError(
                Err.OUT_OF_RANGE, f"SHORT_UPLOAD of {count} bytes, at most {UPLOAD_BYTES_PER_FRAME}"
            )
        if extension != 0:
            raise XcpError(Err.OUT_OF_RANGE, "only address extension 0 exists")
        data = self.memory.read(address, count, self.xcp_page)
        self.mta = address + count
        return [bytes((PID_RES,)) + data]

    def _build_checksum(self, cto: bytes) -> list[bytes]:
        size = _u32(cto, 4)
        if size > MAX_CHECKSUM_BLOCK:
            raise XcpError(
                Err.OUT_OF_RANGE, "block too large", extra=bytes(2) + MAX_CHECKSUM_BLOCK.to_bytes(4, "little")
            )
        if size == 0:
            raise XcpError(Err.OUT_OF_RANGE, "checksum over 0 bytes")
        crc = zlib.crc32(self.memory.read(self.mta, size, self.xcp_page)) & 0xFFFFFFFF
        self.mta += size
        return _ok(CHECKSUM_CRC_32, 0, 0, *crc.to_bytes(4, "little"))

    # -- calibration writes ----------------------------------------------------------------------

    def _download(self, cto: bytes) -> list[bytes]:
        count = cto[1]
        if count == 0:
            raise XcpError(Err.OUT_OF_RANGE, "DOWNLOAD of 0 bytes")
        if self._block_remaining:
            log.debug("%s: DOWNLOAD while a block expected %d more bytes", self.who, self._block_remaining)
            self._block_remaining = 0
        in_frame = min(count, DOWNLOAD_BYTES_PER_FRAME)
        data = cto[2 : 2 + in_frame]
        if len(data) < in_frame:
            raise XcpError(Err.CMD_SYNTAX, "DOWNLOAD carries fewer bytes than it announces")
        self._stage(data)
        if count > DOWNLOAD_BYTES_PER_FRAME:
            self._block_remaining = count - in_frame
            return []
        return self._complete_write()

    def _download_next(self, cto: bytes) -> list[bytes]:
        remaining = cto[1]
        if not self._block_remaining:
            raise XcpError(Err.SEQUENCE, "DOWNLOAD_NEXT without a block in progress")
        if remaining != self._block_remaining:
            expected = self._block_remaining
            self._block_remaining = 0
            raise XcpError(Err.SEQUENCE, f"expected {expected} remaining bytes", extra=bytes((expected,)))
        in_frame = min(remaining, DOWNLOAD_BYTES_PER_FRAME)
        data = cto[2 : 2 + in_frame]
        if len(data) < in_frame:
            self._block_remaining = 0
            raise XcpError(Err.CMD_SYNTAX, "DOWNLOAD_NEXT carries fewer bytes than it announces")
        self._stage(data)
        self._block_remaining -= in_frame
        if self._block_remaining:
            return []
        return self._complete_write()

    def _short_download(self, cto: bytes) -> list[bytes]:
        # 8 header bytes leave no room for data in an 8-byte CTO; longer frames were refused above.
        raise XcpError(Err.OUT_OF_RANGE, "SHORT_DOWNLOAD carries no data on classic CAN; use DOWNLOAD")

    def _stage(self, data: bytes) -> None:
        if self.xcp_page == REFERENCE_PAGE:
            raise XcpError(Err.WRITE_PROTECTED, "the reference page is read-only")
        region = self.memory.region(self.mta, len(data))
        if region in (Region.MEASUREMENT, Region.INFO):
            raise XcpError(Err.WRITE_PROTECTED, f"{self.mta:#x} is read-only")
        if region is not Region.CALIBRATION:
            raise XcpError(
                Err.ACCESS_DENIED, f"{len(data)} bytes at {self.mta:#x} are not calibration memory"
            )
        if self._staging is not None and self._staging.end != self.mta:
            self._drop_staging("the next write did not continue it")
        if self._staging is None:
            self._staging = _Staging(self.mta)
        self._staging.data += data
        self.mta += len(data)

    def _complete_write(self) -> list[bytes]:
        """Answer a write: submit the changed parameters, or keep a write that ends inside one."""
        staging = self._staging
        assert staging is not None
        cells = list(self.layout.cells(staging.start, staging.end))
        if cells and cells[0][0] < staging.start:
            raise XcpError(Err.OUT_OF_RANGE, f"write starts inside {cells[0][1].path}")
        if cells and cells[-1][0] + cells[-1][1].dtype.size > staging.end:
            return _ok()  # completed by the next contiguous DOWNLOAD
        self._staging = None
        current = self.memory.calibration_image(WORKING_PAGE)
        staged = bytearray(current)
        offset = staging.start - self.layout.base
        staged[offset : offset + len(staging.data)] = staging.data
        for address in range(staging.start, staging.end):
            index = address - self.layout.base
            if staged[index] != current[index] and not self.layout.owned(address):
                raise XcpError(Err.ACCESS_DENIED, f"{address:#x} belongs to no parameter (write 0 there)")
        changed = self.layout.changed(current, staged)
        if not changed:
            return _ok()
        for p in changed:
            if p.read_only_reason:
                raise XcpError(Err.WRITE_PROTECTED, f"{p.path} is read-only: {p.read_only_reason}")
        try:
            updates = self.layout.updates(self.service.working, changed, bytes(staged))
        except ValueEncodingError as exc:
            raise XcpError(Err.OUT_OF_RANGE, str(exc)) from None
        self._defer(self.service.submit_updates(updates, self.who))
        return []

    def _defer(self, job: Future[ChangeOutcome]) -> None:
        self._pending = job
        listener = self.completion_listener
        if listener is not None:
            job.add_done_callback(lambda _: listener())

    def _drop_staging(self, why: str) -> None:
        if self._staging is not None:
            log.warning(
                "%s: incomplete write of %d bytes at %#x discarded: %s",
                self.who,
                len(self._staging.data),
                self._staging.start,
                why,
            )
        self._staging = None
        self._block_remaining = 0

    def _keep_refusal(self, reason: str) -> None:
        encoded = reason.encode()
        self.last_refusal = encoded[:MAX_REFUSAL_BYTES].decode(errors="ignore").encode()

    def _user_cmd(self, cto: bytes) -> list[bytes]:
        """USER_CMD last refusal: [0xF1, 0x01, offset u16] answers [0xFF, length u16, up to 5 bytes
        of the reason from offset]; the master asks from offset 0 in steps of 5 until it has length."""
        if cto[1] != USER_LAST_REFUSAL:
            raise XcpError(Err.OUT_OF_RANGE, f"no user command {cto[1]:#04x}")
        if len(cto) < 4:
            raise XcpError(Err.CMD_SYNTAX, "USER_CMD last refusal needs a 2-byte offset")
        offset = _u16(cto, 2)
        text = self.last_refusal[offset : offset + REFUSAL_BYTES_PER_FRAME]
        return [bytes((PID_RES,)) + len(self.last_refusal).to_bytes(2, "little") + text]

    # -- pages -----------------------------------------------------------------------------------

    def _set_cal_page(self, cto: bytes) -> list[bytes]:
        mode, segment, page = cto[1], cto[2], cto[3]
        if not mode & (PAGE_MODE_ECU | PAGE_MODE_XCP):
            raise XcpError(Err.MODE_NOT_VALID, f"SET_CAL_PAGE mode {mode:#04x}")
        if segment != CALIBRATION_SEGMENT and not mode & PAGE_MODE_ALL:
            raise XcpError(Err.SEGMENT_NOT_VALID, f"segment {segment}")
        if page not in PAGES:
            raise XcpError(Err.PAGE_NOT_VALID, f"page {page}")
        if mode & PAGE_MODE_XCP:
            self.xcp_page = page
        if mode & PAGE_MODE_ECU and page != self.service.ecu_page:
            self._defer(self.service.submit_ecu_page(page, self.who))
            return []
        return _ok()

    def _get_cal_page(self, cto: bytes) -> list[bytes]:
        mode, segment = cto[1], cto[2]
        if segment != CALIBRATION_SEGMENT:
            raise XcpError(Err.SEGMENT_NOT_VALID, f"segment {segment}")
        if mode == PAGE_MODE_ECU:
            return _ok(0, 0, self.service.ecu_page)
        if mode == PAGE_MODE_XCP:
            return _ok(0, 0, self.xcp_page)
        raise XcpError(Err.MODE_NOT_VALID, f"GET_CAL_PAGE mode {mode:#04x}")

    def _copy_cal_page(self, cto: bytes) -> list[bytes]:
        source_segment, source, target_segment, target = cto[1], cto[2], cto[3], cto[4]
        if source_segment != CALIBRATION_SEGMENT or target_segment != CALIBRATION_SEGMENT:
            raise XcpError(Err.SEGMENT_NOT_VALID, "only segment 0 exists")
        if source not in PAGES or target not in PAGES:
            raise XcpError(Err.PAGE_NOT_VALID, f"pages {source} → {target}")
        if target == REFERENCE_PAGE and source != target:
            raise XcpError(Err.WRITE_PROTECTED, "the reference page is read-only")
        if source == target:
            return _ok()
        self._defer(self.service.submit_revert(self.who))
        return []

    # -- DAQ -------------------------------------------------------------------------------------

    def _get_daq_processor_info(self, cto: bytes) -> list[bytes]:
        return _ok(DAQ_PROPERTIES, *MAX_DAQ_LISTS.to_bytes(2, "little"),
                   *len(self.events).to_bytes(2, "little"), 0, 0)  # fmt: skip

    def _get_daq_resolution_info(self, cto: bytes) -> list[bytes]:
        timestamp_mode = (DAQ_TIMESTAMP_UNIT_1US << 4) | TIMESTAMP_SIZE  # size code = bytes for 1, 2, 4
        return _ok(1, MAX_ODT_ENTRY_SIZE, 1, 0, timestamp_mode, 1, 0)

    def _get_daq_event_info(self, cto: bytes) -> list[bytes]:
        number = _u16(cto, 2)
        if not 0 <= number < len(self.events):
            raise XcpError(Err.OUT_OF_RANGE, f"no event channel {number}")
        event = self.events[number]
        name = f"event{number}"
        self.mta = self.info.address[name]
        properties = EVENT_CONSISTENCY_DAQ | EVENT_SUPPORTS_DAQ
        return _ok(
            properties, 0xFF, self.info.length[name], event.cycle_ms, EVENT_TIME_UNIT_1MS, event.priority
        )

    def _free_daq(self, cto: bytes) -> list[bytes]:
        self.daq.free()
        return _ok()

    def _alloc_daq(self, cto: bytes) -> list[bytes]:
        self.daq.alloc_daq(_u16(cto, 2))
        return _ok()

    def _alloc_odt(self, cto: bytes) -> list[bytes]:
        self.daq.alloc_odt(_u16(cto, 2), cto[4])
        return _ok()

    def _alloc_odt_entry(self, cto: bytes) -> list[bytes]:
        self.daq.alloc_odt_entry(_u16(cto, 2), cto[4], cto[5])
        return _ok()

    def _set_daq_ptr(self, cto: bytes) -> list[bytes]:
        self.daq.set_pointer(_u16(cto, 2), cto[4], cto[5])
        return _ok()

    def _write_daq(self, cto: bytes) -> list[bytes]:
        self.daq.write_entry(cto[1], cto[2], cto[3], _u32(cto, 4))
        return _ok()

    def _set_daq_list_mode(self, cto: bytes) -> list[bytes]:
        self.daq.set_mode(cto[1], _u16(cto, 2), _u16(cto, 4), cto[6])
        return _ok()

    def _start_stop_daq_list(self, cto: bytes) -> list[bytes]:
        return _ok(self.daq.start_stop(cto[1], _u16(cto, 2)))

    def _start_stop_synch(self, cto: bytes) -> list[bytes]:
        self.daq.start_stop_synch(cto[1])
        return _ok()
