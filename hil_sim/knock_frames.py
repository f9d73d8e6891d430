"""The diesel cylinder of a scenario with a ``[diesel]`` section, and its knock frames on the bus.

Each injection burns one cycle of ``hil_sim.diesel`` (blend from the scenario's schedule, main
pulse from INJECTOR_CMD or fixed by the bench) and, once the crank has passed the knock window,
sends CRANK_SYNC, the window's KNOCK_SAMPLES (CAN FD, 28 int16 samples per frame) and HIL_TRUTH
page 1 (TrueMfb75, TrueBlend, TrueImep). Layouts come from the DBC: headers are packed with the
signal packer, the samples as one little-endian int16 block whose position is checked against the
KNOCK_SAMPLES signals at start.
"""

from __future__ import annotations

import math
import re
from collections import deque
from collections.abc import Callable
from typing import NamedTuple

import numpy as np
from cantools.database.can import Database, Message

from hil_sim.codec import SignalPacker, SimFrame, TxMessage
from hil_sim.diesel import DIESEL, Blend, DieselCycle, DieselEngineModel, InjectionSettings, KnockSensorConfig
from hil_sim.diesel.injection import MAX_PULSE_MS
from hil_sim.e2e import COUNTER_MODULUS, crc8
from hil_sim.scenario import DieselSection

__all__ = ["CycleTruth", "DieselCylinder"]

CYCLE_MODULUS = 4096  # CRANK_SYNC.CycleCounter, 12 bits
MICROVOLT = 1e-6
TRUTH_COMBUSTION_PAGE = 1
_SAMPLE = re.compile(r"Sample\d+")
_RETAINED_CYCLES = 4  # full cycles kept for plots (knock trace, MFB curve)


class CycleTruth(NamedTuple):
    """What the combustion analyser would have said about one cycle."""

    cycle: int  # CycleCounter as sent
    t_s: float  # injection time
    speed_rpm: float
    biodiesel_fraction: float
    main_pulse_ms: float
    true_mfb75_deg: float  # NaN on a misfire
    imep_bar: float
    fuel_mg: float
    misfire: bool


class _SampleFrames:
    """KNOCK_SAMPLES: header by the packer, samples as one int16 block after it."""

    def __init__(self, message: Message) -> None:
        samples = sorted((s for s in message.signals if _SAMPLE.fullmatch(s.name)), key=lambda s: s.start)
        first = samples[0].start
        for k, s in enumerate(samples):
            if (s.start, s.length, s.is_signed, s.byte_order) != (first + 16 * k, 16, True, "little_endian"):
                raise ValueError(f"{message.name}.{s.name}: not the {k}th of consecutive int16 samples")
        self.name = message.name
        self.frame_id = message.frame_id
        self.length = message.length
        self.per_frame = len(samples)
        self.sent = 0
        self._offset = first // 8
        header = {s.name for s in message.signals if not _SAMPLE.fullmatch(s.name)}
        self._pack = SignalPacker(message, names=header).pack
        self.counter = COUNTER_MODULUS - 1

    def frames(self, timestamp: float, cycle: int, counts: np.ndarray, scale_uv: float) -> list[SimFrame]:
        out = []
        for index in range(-(-counts.size // self.per_frame)):
            chunk = counts[index * self.per_frame : (index + 1) * self.per_frame]
            self.counter = (self.counter + 1) % COUNTER_MODULUS
            word = self._pack(
                {
                    "CycleCounter": cycle,
                    "FrameIndex": index,
                    "SamplesInFrame": chunk.size,
                    "SampleScale": scale_uv,
                }
            )
            data = bytearray(self.length)
            data[: self._offset] = (word | self.counter << 8).to_bytes(self._offset, "little")
            data[self._offset : self._offset + 2 * chunk.size] = chunk.astype("<i2").tobytes()
            data[0] = crc8(bytes(data[1:]) + bytes((self.frame_id & 0xFF,)))
            out.append(SimFrame.make(timestamp, self.frame_id, data, True))
        self.sent += len(out)
        return out


class DieselCylinder:
    """The cylinder's cycles and the frames that report them."""

    def __init__(
        self, section: DieselSection, db: Database, truth_tx: TxMessage, seed: int, tick_s: float
    ) -> None:
        self.section = section
        self.model = DieselEngineModel(
            sensor_config=KnockSensorConfig(
                window_start_deg=section.knock_window_start_deg, window_end_deg=section.knock_window_end_deg
            ),
            seed=seed,
        )
        self._sync = TxMessage(db.get_message_by_name("CRANK_SYNC"), tick_s, False)
        self._samples = _SampleFrames(db.get_message_by_name("KNOCK_SAMPLES"))
        self._truth_tx = truth_tx
        self._pending: deque[tuple[int, DieselCycle, int]] = deque()
        self.truths: list[CycleTruth] = []
        self.recent: deque[DieselCycle] = deque(maxlen=_RETAINED_CYCLES)
        self.cycles = 0

    def biodiesel_fraction(self, t_s: float) -> float:
        return self.section.biodiesel_percent_at(t_s) / 100.0

    def stoich_afr(self, t_s: float) -> float:
        return Blend(self.biodiesel_fraction(t_s)).properties.stoich_afr

    def alpha(self, t_s: float) -> float:
        """Fuel gain of the blend against diesel, the α an AFR controller would identify."""
        return self.stoich_afr(t_s) / DIESEL.stoich_afr

    def inject(self, tick: int, tick_s: float, speed_rpm: float, ecu_pulse_ms: float) -> CycleTruth:
        """Burn the cycle whose main injection is now; its frames go out when the window has passed."""
        s = self.section
        t_s = tick * tick_s
        main_pulse = (
            s.main_pulse_ms if s.main_pulse_ms is not None else min(max(ecu_pulse_ms, 0.0), MAX_PULSE_MS)
        )
        injection = InjectionSettings(
            s.main_timing_deg_btdc, main_pulse, s.pilot_timing_deg_btdc, s.pilot_pulse_ms
        )
        cycle = self.model.cycle(speed_rpm, Blend(self.biodiesel_fraction(t_s)), injection)
        counter = self.cycles % CYCLE_MODULUS
        self.cycles += 1
        degrees_to_window_end = s.main_timing_deg_btdc + s.knock_window_end_deg
        ticks = math.ceil(degrees_to_window_end / (6.0 * speed_rpm * tick_s))
        self._pending.append((tick + max(ticks, 1), cycle, counter))
        truth = CycleTruth(
            counter,
            t_s,
            speed_rpm,
            cycle.blend.biodiesel_fraction,
            main_pulse,
            float(cycle.true_mfb75_deg),
            float(cycle.imep_bar),
            float(cycle.fuel_mass_mg),
            bool(cycle.misfire),
        )
        self.truths.append(truth)
        self.recent.append(cycle)
        return truth

    @property
    def frames_sent(self) -> dict[str, int]:
        """The knock frames sent so far (HIL_TRUTH's page 1 is counted with HIL_TRUTH)."""
        return {self._sync.name: self._sync.sent, self._samples.name: self._samples.sent}

    @property
    def next_send_tick(self) -> int | None:
        return self._pending[0][0] if self._pending else None

    def send_due(self, tick: int, tick_s: float, send: Callable[[SimFrame], None]) -> None:
        """Send every cycle whose window ended by ``tick``."""
        while self._pending and self._pending[0][0] <= tick:
            _, cycle, counter = self._pending.popleft()
            t_s = tick * tick_s
            sync = self._sync
            sync.values.update(
                CycleCounter=counter,
                WindowStart=round(cycle.window_start_deg),
                EngineSpeed=cycle.speed_rpm,
                SampleRate=cycle.sample_rate_hz,
                SampleCount=cycle.sample_count,
            )
            send(sync.frame(t_s))
            scale_uv = cycle.knock_full_scale_v / 32768.0 / MICROVOLT
            for frame in self._samples.frames(t_s, counter, cycle.knock_counts(), scale_uv):
                send(frame)
            values = self._truth_tx.values
            mfb75 = cycle.true_mfb75_deg
            values.update(
                TrueCycleCounter=counter,
                TrueMfb75=min(max(mfb75, -50.0), 154.0) if math.isfinite(mfb75) else "SNA",
                TrueBlend=100.0 * cycle.blend.biodiesel_fraction,
                TrueImep=min(max(cycle.imep_bar, 0.0), 655.0),
            )
            send(self._truth_tx.frame(t_s, page=TRUTH_COMBUSTION_PAGE))
