"""The CAN node around the engine model: every signal it sends has one source, every fault kind one
effect on frames, and the frames are a view of the model that changes none of its physics."""

from __future__ import annotations

import typing
from pathlib import Path

import can
import pytest

from hil_sim import VirtualEngine, load_scenario
from hil_sim.faults import FRAME_FAULTS
from hil_sim.model.engine import EngineModel, Truth
from hil_sim.scenario import FaultKind
from hil_sim.signals import signal_sources
from tests.hil_sim.conftest import DB, DBC_PATH, Rig

ENGINE_NODES = {"ENGINE", "LNT", "HIL"}


def cyclic_engine_messages() -> set[str]:
    return {
        m.name
        for m in DB.messages
        if set(m.senders) & ENGINE_NODES and m.send_type != "Event" and m.cycle_time
    }


def test_the_signal_table_sends_every_cyclic_message_of_the_engine_nodes() -> None:
    assert set(signal_sources(EngineModel(load_scenario("steady-gasoline")))) == cyclic_engine_messages()


def test_a_dbc_signal_without_a_source_stops_the_engine_at_start(tmp_path: Path) -> None:
    """A signal added to the contract but not to hil_sim.signals must not go out as a silent 0."""
    text = DBC_PATH.read_text()
    speed = ' SG_ EngineSpeed : 16|16@1+ (0.25,0) [0|8000] "rpm" ECU\n'
    assert speed in text
    dbc = tmp_path / "engine.dbc"
    dbc.write_text(text.replace(speed, speed + ' SG_ OilTemp : 32|8@1+ (1,-40) [-40|215] "degC" ECU\n'))
    bus = can.Bus(interface="virtual", channel="hil-node-missing-source")
    try:
        with pytest.raises(ValueError, match=r"ENGINE_SPEED: .*hil_sim.signals \(without: \['OilTemp'\]"):
            VirtualEngine(bus, load_scenario("steady-gasoline"), dbc_path=dbc)
    finally:
        bus.shutdown()


def test_every_fault_kind_acts_on_a_signal_or_frame_the_node_sends() -> None:
    assert set(FRAME_FAULTS) == set(typing.get_args(FaultKind))
    sources = signal_sources(EngineModel(load_scenario("steady-gasoline")))
    for kind, effect in FRAME_FAULTS.items():
        assert effect.message in sources, kind
        assert effect.signal is None or effect.signal in sources[effect.message], kind


def run_model_alone(model: EngineModel, commands: dict[int, float], end_tick: int) -> list[Truth]:
    """The model stepped with no bus at all, commands applied at the given ticks; truth every 25 ms."""
    truths = []
    for tick in range(0, end_tick + 1, 25):
        while model.tick < tick:
            model.step_to(min(tick, model.next_event_tick))
        truths.append(model.truth)
        if tick in commands:
            model.command(commands[tick])
    return truths


@pytest.mark.parametrize("name", ["maf-bias-3pct", "diesel-blend-switch"])
def test_the_model_alone_gives_the_truth_the_engine_on_the_bus_gives(make_rig, name: str) -> None:
    """Same scenario and commands: the frames, E2E and schedule change nothing in the physics."""
    scenario = load_scenario(name)
    rig: Rig = make_rig(scenario)
    start = rig.engine.truth.pulse_ms
    pulse = DB.get_message_by_name("INJECTOR_CMD").get_signal_by_name("InjectorPulse")
    pulses = {  # on the signal's resolution, as the engine decodes them
        tick: round(start * (0.9 + 0.02 * (k % 11)) / pulse.scale) * pulse.scale + pulse.offset
        for k, tick in enumerate(range(100, 3000, 100))
    }
    on_bus = []
    for tick in range(0, 3001, 25):
        rig.run_to(tick / 1000, keep=False)
        on_bus.append(rig.engine.truth)
        if tick in pulses:
            rig.command(pulses[tick])
    alone = run_model_alone(EngineModel(scenario), pulses, 3000)
    assert alone == on_bus
    assert len({truth.pulse_ms for truth in alone}) > 10  # the commands did reach the cylinder
    assert len({truth.fuel_mg for truth in alone}) > 10
