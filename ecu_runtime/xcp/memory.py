"""The address space a master sees: the calibration segment, the measurements and read-only strings.

Three disjoint ranges (address extension 0):

- ``CAL_BASE``: the calibration segment (:mod:`.layout`), as the page selected for XCP access holds
  it: page 0 is the working page (what the runtime uses, writable), page 1 the reference page (the
  shipped calibration, read-only).
- ``MEAS_BASE``: the measurement signals (:mod:`.measurements`), read-only.
- ``INFO_BASE``: strings a master uploads after GET_ID and GET_DAQ_EVENT_INFO, and the EPK (the
  layout identifier the A2L names, so a master can tell an A2L that does not match this image).

Anything else is not accessible (ERR_ACCESS_DENIED). The segment image is encoded once per
calibration object and cached, so reads cost a slice.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from enum import Enum

from ecu_runtime.calibration import Calibration
from ecu_runtime.xcp.constants import Err, XcpError
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.measurements import MeasurementRegistry

INFO_BASE = 0x0003_0000

WORKING_PAGE = 0
REFERENCE_PAGE = 1
PAGES = (WORKING_PAGE, REFERENCE_PAGE)


class Region(Enum):
    CALIBRATION = "calibration"
    MEASUREMENT = "measurement"
    INFO = "info"


class InfoArea:
    """Named read-only ASCII strings laid out one after the other from ``base``."""

    def __init__(self, strings: Mapping[str, str], base: int = INFO_BASE) -> None:
        self.base = base
        self.address: dict[str, int] = {}
        self.length: dict[str, int] = {}
        data = bytearray()
        for name, text in strings.items():
            encoded = text.encode("ascii")
            self.address[name] = base + len(data)
            self.length[name] = len(encoded)
            data += encoded
        self.data = bytes(data)

    @property
    def end(self) -> int:
        return self.base + len(self.data)

    def contains(self, address: int, length: int) -> bool:
        return self.base <= address and address + length <= self.end


class MemoryMap:
    """Reads by address; ``page_calibration(page)`` supplies the calibration a page holds now."""

    def __init__(
        self,
        layout: CalibrationLayout,
        page_calibration: Callable[[int], Calibration],
        registry: MeasurementRegistry,
        info: InfoArea,
    ) -> None:
        self.layout = layout
        self.page_calibration = page_calibration
        self.registry = registry
        self.info = info
        self._images: dict[int, tuple[Calibration, bytes]] = {}

    def calibration_image(self, page: int) -> bytes:
        cal = self.page_calibration(page)
        cached = self._images.get(page)
        if cached is None or cached[0] is not cal:
            cached = (cal, self.layout.encode(cal))
            self._images[page] = cached
        return cached[1]

    def region(self, address: int, length: int) -> Region | None:
        if self.layout.contains(address, length):
            return Region.CALIBRATION
        if self.registry.contains(address, length):
            return Region.MEASUREMENT
        if self.info.contains(address, length):
            return Region.INFO
        return None

    def read(self, address: int, length: int, page: int, measurements: bytes | None = None) -> bytes:
        """``length`` bytes at ``address``; ``measurements`` is a snapshot to read signals from, if taken."""
        region = self.region(address, length)
        if region is Region.CALIBRATION:
            start = address - self.layout.base
            return self.calibration_image(page)[start : start + length]
        if region is Region.MEASUREMENT:
            snapshot = measurements if measurements is not None else self.registry.snapshot()
            start = address - self.registry.base
            return snapshot[start : start + length]
        if region is Region.INFO:
            start = address - self.info.base
            return self.info.data[start : start + length]
        raise XcpError(Err.ACCESS_DENIED, f"{length} bytes at {address:#x} are not in one accessible range")
