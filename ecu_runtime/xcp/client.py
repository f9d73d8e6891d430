"""A thin calibration client on pyxcp (the real XCP master), for ``ecu-runtime cal`` and the benches.

It knows the memory image from the same calibration file the A2L is generated from, checks with
GET_ID that the ECU runs that image, unlocks calibration with the key file, and reads and writes
parameters by path. Several parameters given together are written as few DOWNLOAD blocks as
their addresses allow; each block (at most 255 bytes) is one atomic change on the ECU, so
parameters of one section (e.g. alpha_min, alpha_max, alpha_initial) change together. pyxcp is
imported here only, so the runtime itself never loads it.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from types import SimpleNamespace, TracebackType
from typing import Any

from ecu_runtime.calibration import Calibration, with_updates
from ecu_runtime.xcp.can_transport import DEFAULT_IDS, XcpCanIds
from ecu_runtime.xcp.constants import Err
from ecu_runtime.xcp.layout import CalibrationLayout, Parameter, ValueEncodingError
from ecu_runtime.xcp.protocol import USER_LAST_REFUSAL, SlaveIdentity
from ecu_runtime.xcp.security import compute_key

MAX_BLOCK_BYTES = 255

# What an error code means where the ECU gives no reason of its own (see CalibrationClient.last_refusal).
_EXPLANATIONS = {
    Err.ACCESS_LOCKED: "calibration is locked (give the key file)",
    Err.ACCESS_DENIED: "not accessible (an ECU without a key file cannot be unlocked)",
    Err.OUT_OF_RANGE: "refused by the ECU's calibration model (its audit log has the rule)",
    Err.WRITE_PROTECTED: "read-only",
    Err.RESOURCE_TEMPORARY_NOT_ACCESSIBLE: "unlocking is blocked for a while after wrong keys",
    Err.CMD_BUSY: "the ECU is busy with the previous change",
}


class ClientError(RuntimeError):
    """A request the ECU refused or could not answer, in words."""


@dataclass(frozen=True)
class Block:
    """Neighbouring parameters written by one DOWNLOAD block (atomic on the ECU)."""

    address: int
    data: bytes
    paths: tuple[str, ...]


def plan_blocks(layout: CalibrationLayout, values: Mapping[str, Any], current: bytes) -> list[Block]:
    """The DOWNLOAD blocks for ``values`` (path → value).

    Parameters within one block's reach (255 bytes from the first) share it; what lies between them
    is filled from ``current`` (the ECU's working page as just read), so it does not change and only
    the given parameters do, atomically. Raises ClientError for an unknown path or a value the
    parameter cannot hold.
    """
    chosen: list[tuple[Parameter, bytes]] = []
    for path, value in values.items():
        p = layout.by_path.get(path)
        if p is None:
            raise ClientError(f"{path}: no such calibration parameter in this image")
        try:
            chosen.append((p, p.encode(value)))
        except (ValueError, TypeError, IndexError, ValueEncodingError, OverflowError) as exc:
            raise ClientError(f"{path} = {value!r}: not a value of this parameter ({exc})") from None
    chosen.sort(key=lambda item: item[0].address)
    blocks: list[Block] = []
    start = end = None
    data = bytearray()
    paths: list[str] = []
    for p, encoded in chosen:
        if end is not None and start is not None and p.end - start <= MAX_BLOCK_BYTES:
            data += current[end - layout.base : p.address - layout.base]
        else:
            if start is not None:
                blocks.append(Block(start, bytes(data), tuple(paths)))
            start, data, paths = p.address, bytearray(), []
        if p.size > MAX_BLOCK_BYTES:
            raise ClientError(f"{p.path}: {p.size} bytes, more than one {MAX_BLOCK_BYTES}-byte block")
        data += encoded
        paths.append(p.path)
        end = p.end
    if start is not None:
        blocks.append(Block(start, bytes(data), tuple(paths)))
    return blocks


WRITE_TIMEOUT_S = 30.0
"""How long a write waits for its answer by default: the ECU answers a DOWNLOAD when the change
is validated, redesigned and certified (docs/xcp.md, "Writes"), which takes up to a few seconds
and, in a design process still starting on a slow machine, longer; other commands answer at once."""


def pyxcp_config(
    interface: str,
    channel: str,
    ids: XcpCanIds = DEFAULT_IDS,
    secret: bytes | None = None,
    timeout_s: float = 2.0,
    bitrate: int | None = None,
) -> SimpleNamespace:
    """pyxcp's configuration without a config file: CAN, seed & key as a Python function."""
    from pyxcp.config import General, Transport  # noqa: PLC0415 - pyxcp only where a master is used
    from traitlets.config import Config  # noqa: PLC0415

    config = Config()
    config.Transport.layer = "CAN"
    config.Transport.timeout = timeout_s
    config.Transport.Can.interface = interface
    config.Transport.Can.channel = channel
    config.Transport.Can.can_id_master = ids.command
    config.Transport.Can.can_id_slave = ids.response
    if bitrate is not None:
        config.Transport.Can.bitrate = bitrate
    config.General.disable_error_handling = True
    if secret is not None:
        config.General.seed_n_key_function = lambda resource, seed: compute_key(secret, bytes(seed))
    return SimpleNamespace(general=General(config=config), transport=Transport(config=config))


class CalibrationClient(AbstractContextManager["CalibrationClient"]):
    """One XCP session with an ECU running the image of ``layout`` / ``identity``; a pyxcp DAQ
    ``policy`` (DaqOnlinePolicy) makes it a measuring session too (DAQ is then unlocked as well)."""

    def __init__(
        self,
        layout: CalibrationLayout,
        identity: SlaveIdentity,
        interface: str,
        channel: str,
        ids: XcpCanIds = DEFAULT_IDS,
        secret: bytes | None = None,
        timeout_s: float = 2.0,
        bitrate: int | None = None,
        policy: Any = None,
        write_timeout_s: float | None = None,
    ) -> None:
        self.layout = layout
        self.identity = identity
        self._config = pyxcp_config(interface, channel, ids, secret, timeout_s, bitrate)
        self.write_timeout_s = max(timeout_s, WRITE_TIMEOUT_S) if write_timeout_s is None else write_timeout_s
        self._secret = secret
        self._policy = policy
        self._master: Any = None

    def __enter__(self) -> CalibrationClient:
        from pyxcp.master import Master  # noqa: PLC0415

        logging.getLogger("pyxcp").setLevel(logging.ERROR)
        self._master = Master("can", config=self._config, policy=self._policy).__enter__()
        try:
            with self._errors("CONNECT"):
                self._master.connect()
                self._master.getCommModeInfo()
                found = self._master.identifier(1)
            if found != self.identity.mc2_name:
                raise ClientError(
                    f"the ECU runs image {found!r}, the calibration file describes {self.identity.mc2_name!r}"
                )
            if self._secret is not None:
                with self._errors("unlock"):
                    self._master.cond_unlock("CALPAG" if self._policy is None else "CALPAG, DAQ")
        except BaseException:
            self._master.__exit__(None, None, None)
            raise
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        try:
            with self._errors("DISCONNECT"):
                self._master.disconnect()
        except ClientError:
            if exc is None:
                raise
            # the session failed already (e.g. a write timed out and the ECU is still busy with it):
            # that error is the one to report, not the DISCONNECT refused after it
        finally:
            self._master.__exit__(None, None, None)

    @property
    def master(self) -> Any:
        """The pyxcp master of this session (for raw commands)."""
        return self._master

    def read_bytes(self, address: int, length: int) -> bytes:
        with self._errors(f"read {length} bytes at {address:#x}"):
            self._master.setMta(address)
            return bytes(self._master.fetch(length))

    def read(self, paths: Sequence[str]) -> dict[str, Any]:
        """Values of ``paths`` as the ECU's working page holds them."""
        values = {}
        for path in paths:
            p = self._parameter(path)
            values[path] = p.decode(self.read_bytes(p.address, p.size))
        return values

    def read_all(self) -> dict[str, Any]:
        image = self.read_image()
        base = self.layout.base
        return {p.path: p.decode(image[p.address - base : p.end - base]) for p in self.layout.parameters}

    def read_image(self) -> bytes:
        """The ECU's working page: every parameter's bytes."""
        return self.read_bytes(self.layout.base, self.layout.size)

    def running_calibration(self, base: Calibration, image: bytes) -> Calibration:
        """``base`` (the file the ECU was started with) with the values ``image`` (its working page
        as read) holds: the calibration the ECU runs, which a change is validated against."""
        return with_updates(base, self.layout.updates(base, self.layout.parameters, image))

    def write(self, values: Mapping[str, Any], current: bytes | None = None) -> list[Block]:
        """Write ``values`` (path → value) in as few atomic blocks as the addresses allow.

        ``current`` is the working page to fill gaps between the parameters from; read if not given.
        """
        image = current if current is not None else self.read_image()
        blocks = plan_blocks(self.layout, values, image)
        transport = self._master.transport
        answer_ns = transport.timeout
        transport.timeout = int(self.write_timeout_s * 1e9)  # pyxcp counts in ns
        try:
            for block in blocks:
                with _ErrorTranslation(", ".join(block.paths), self.last_refusal):
                    self._master.push(block.address, 0, block.data)
        finally:
            transport.timeout = answer_ns
        return blocks

    def last_refusal(self) -> str:
        """The ECU's reason for the last command it refused in this session ("" if it gave none),
        read with the USER_CMD last-refusal sub-command five bytes at a time (docs/xcp.md)."""
        text = bytearray()
        while True:
            answer = bytes(self._master.userCmd(USER_LAST_REFUSAL, len(text).to_bytes(2, "little")))
            length, chunk = int.from_bytes(answer[:2], "little"), answer[2:]
            text += chunk
            if len(text) >= length or not chunk:
                return text[:length].decode(errors="replace")

    def _parameter(self, path: str) -> Parameter:
        p = self.layout.by_path.get(path)
        if p is None:
            raise ClientError(f"{path}: no such calibration parameter in this image")
        return p

    def _errors(self, what: str) -> _ErrorTranslation:
        return _ErrorTranslation(what)


class _ErrorTranslation(AbstractContextManager[None]):
    """pyxcp's exceptions as one ClientError line naming what was being done."""

    def __init__(self, what: str, reason: Callable[[], str] | None = None) -> None:
        self.what = what
        self.reason = reason
        """Asks the ECU why it refused (a write's refusal has the model's or the design's words)."""

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> bool:
        if exc is None or isinstance(exc, ClientError):
            return False
        from pyxcp.types import XcpResponseError, XcpTimeoutError  # noqa: PLC0415

        if isinstance(exc, XcpResponseError):
            code = Err(int(exc.get_error_code()))
            explanation = self._reason() or _EXPLANATIONS.get(code, "refused")
            raise ClientError(f"{self.what}: ERR_{code.name}: {explanation}") from None
        if isinstance(exc, XcpTimeoutError):
            raise ClientError(
                f"{self.what}: no answer from the ECU (is ecu-runtime run serving XCP?)"
            ) from None
        return False

    def _reason(self) -> str:
        """The ECU's own reason, or "" when there is none or the ECU cannot tell (no user command)."""
        if self.reason is None:
            return ""
        from pyxcp.types import XcpResponseError, XcpTimeoutError  # noqa: PLC0415

        try:
            return self.reason()
        except (XcpResponseError, XcpTimeoutError):
            return ""


def iter_rows(layout: CalibrationLayout, values: Mapping[str, Any]) -> Iterator[tuple[str, str, str]]:
    """(path, value, unit) for a listing."""
    for path, value in values.items():
        p = layout.by_path[path]
        yield path, repr(value) if isinstance(value, str) else str(value), p.unit
