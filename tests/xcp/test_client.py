"""The pyxcp-based client and the `a2l` and `cal` commands, against a served slave on the virtual bus."""

from __future__ import annotations

import argparse
import json
import struct
import threading
import time
from concurrent.futures import Future

import pytest
from pya2l import model

from ecu_runtime.calibration import with_updates
from ecu_runtime.cli.main import main
from ecu_runtime.xcp import a2l_cmd, cal_cmd
from ecu_runtime.xcp.client import CalibrationClient, ClientError, plan_blocks
from ecu_runtime.xcp.layout import CalibrationLayout
from ecu_runtime.xcp.persistence import toml_text
from ecu_runtime.xcp.protocol import slave_identity

from .conftest import parse_a2l
from .helpers import SECRET, make_stack, served, unique_channel


def cli(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="ecu-runtime")
    sub = parser.add_subparsers(dest="command", required=True)
    a2l_cmd.register(sub)
    cal_cmd.register(sub)
    args = parser.parse_args(argv)
    return args.run(args)


@pytest.fixture(scope="module")
def layout(calibration):
    return CalibrationLayout.from_calibration(calibration)


def test_parameters_of_one_section_share_one_block(layout, calibration):
    image = layout.encode(calibration)
    blocks = plan_blocks(layout, {"adaptation.alpha_max": 1.6, "adaptation.alpha_min": 1.05}, image)
    assert [b.paths for b in blocks] == [("adaptation.alpha_min", "adaptation.alpha_max")]
    assert blocks[0].data == struct.pack("<2d", 1.05, 1.6)


def test_a_block_carries_the_current_bytes_between_its_parameters(layout, calibration):
    image = layout.encode(calibration)
    (block,) = plan_blocks(
        layout, {"references.open_loop_lambda": 1.25, "references.regen_lambda": 0.98}, image
    )
    assert block.data == struct.pack("<2d", 1.25, 0.98)
    (block,) = plan_blocks(layout, {"adaptation.gain_regular": 0.02, "adaptation.gain_regen": 0.01}, image)
    assert block.data == struct.pack("<3d", 0.02, 0.005, 0.01)  # gain_open_loop as it is


def test_distant_parameters_get_blocks_of_their_own(layout, calibration):
    blocks = plan_blocks(
        layout, {"plant.tau1_s": 0.07, "modes.air_ratio_time_constant_s": 1.5}, layout.encode(calibration)
    )
    assert [b.paths for b in blocks] == [("plant.tau1_s",), ("modes.air_ratio_time_constant_s",)]


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"plant.nothing": 1.0}, "no such calibration parameter"),
        ({"adaptation.scheme": "fast"}, "not a value"),
    ],
)
def test_bad_requests_are_refused_before_sending(layout, calibration, values, message):
    with pytest.raises(ClientError, match=message):
        plan_blocks(layout, values, layout.encode(calibration))


def test_a2l_command_writes_a_file_the_parser_reads(tmp_path, capsys, layout):
    output = tmp_path / "ecu.a2l"
    assert cli(["a2l", "-o", str(output), "--can-id-master", "0x600", "--can-id-slave", "0x601"]) == 0
    printed = capsys.readouterr().out
    assert "expect it as ecu_runtime_" in printed
    session = parse_a2l(output)
    characteristics = session.query(model.Characteristic).count()
    axes = session.query(model.AxisPts).count()
    assert f"{characteristics} characteristics, {axes} AXIS_PTS" in printed  # as the parser counts them
    assert characteristics + axes == len(layout.parameters)
    module = session.query(model.Module).one()
    (parsed,) = session.parse_ifdata(module.if_data)
    assert parsed["XCP"][1]["XCP_ON_CAN"][1]["CAN_ID_MASTER"] == 0x600


def test_a2l_command_never_overwrites_a_file_unless_forced(tmp_path, capsys):
    output = tmp_path / "ecu.a2l"
    output.write_text("the calibration engineer's edited A2L")
    assert main(["a2l", "-o", str(output)]) == 2
    err = capsys.readouterr().err
    assert f"{output}: exists; choose another name or pass --force" in err and len(err.splitlines()) == 1
    assert output.read_text() == "the calibration engineer's edited A2L"
    assert main(["a2l", "-o", str(output), "--force"]) == 0
    assert output.read_text().startswith("ASAP2_VERSION") and not (tmp_path / "ecu.partial.a2l").exists()


def error_lines(capsys) -> list[str]:
    """What the command printed on stderr (not a log record another test's handler may add there)."""
    return [line for line in capsys.readouterr().err.splitlines() if line.startswith("ecu-runtime cal:")]


@pytest.fixture
def key_file(tmp_path):
    path = tmp_path / "xcp.key"
    path.write_text(SECRET.hex() + "\n")
    return path


@pytest.fixture
def ecu(stack):
    channel = unique_channel()
    with served(stack.slave, channel):
        yield stack, ["--interface", "virtual", "--channel", channel]


def test_cal_get_reads_the_working_page(ecu, capsys):
    _, bus = ecu
    assert cli(["cal", "get", "references.open_loop_lambda", "plant.cylinders", "--json", *bus]) == 0
    assert json.loads(capsys.readouterr().out) == {"references.open_loop_lambda": 1.3, "plant.cylinders": 1}


def test_cal_set_writes_atomically_and_reads_back(ecu, key_file, capsys):
    stack, bus = ecu
    argv = [
        "cal",
        "set",
        "adaptation.alpha_min=1.05",
        "adaptation.alpha_max=1.6",
        "adaptation.alpha_initial=1.2",
    ]  # a generous timeout: the write's three fsyncs take seconds on a loaded machine's disk
    assert cli([*argv, "--timeout", "10", "--key-file", str(key_file), "--json", *bus]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["blocks"] == [["adaptation.alpha_min", "adaptation.alpha_max", "adaptation.alpha_initial"]]
    assert result["written"] == {
        "adaptation.alpha_min": 1.05,
        "adaptation.alpha_max": 1.6,
        "adaptation.alpha_initial": 1.2,
    }
    assert len(stack.audit.entries()) == 1


def test_a_write_left_unanswered_is_the_error_reported_not_the_disconnect_after_it(
    ecu, key_file, capsys, monkeypatch
):
    stack, bus = ecu
    monkeypatch.setattr(stack.service, "submit_updates", lambda updates, who: Future())  # never done
    argv = ["cal", "set", "references.open_loop_lambda=1.25", "--timeout", "0.5", "--key-file", str(key_file)]
    assert cli([*argv, *bus]) == 2
    err = capsys.readouterr().err
    assert "references.open_loop_lambda: no answer from the ECU" in err
    assert "DISCONNECT" not in err  # refused with ERR_CMD_BUSY while the write is pending


def test_a_write_waits_for_an_answer_longer_than_other_commands(ecu, key_file, capsys, monkeypatch):
    """A DOWNLOAD is answered after the redesign and the stability check: 1 s here, past the 0.5 s
    every other command gets (a write's own timeout is 30 s unless --timeout is given)."""
    stack, bus = ecu
    original = stack.service.submit_updates

    def answered_after_a_second(updates, who):
        done = Future()

        def later():
            time.sleep(1.0)
            done.set_result(original(updates, who).result())

        threading.Thread(target=later, daemon=True).start()
        return done

    monkeypatch.setattr(stack.service, "submit_updates", answered_after_a_second)
    identity = slave_identity(stack.layout, stack.registry)
    channel = bus[-1]
    with CalibrationClient(
        stack.layout, identity, "virtual", channel, secret=SECRET, timeout_s=0.5
    ) as ecu_client:
        ecu_client.write({"references.open_loop_lambda": 1.25})
        assert ecu_client.master.transport.timeout == int(0.5e9)  # back to the other commands' timeout
    assert stack.service.working.references.open_loop_lambda == 1.25
    assert cli(["cal", "set", "references.open_loop_lambda=1.2", "--key-file", str(key_file), *bus]) == 0


def test_cal_set_refuses_on_the_host_with_the_models_line_and_writes_nothing(ecu, key_file, capsys):
    stack, bus = ecu
    argv = ["cal", "set", "references.open_loop_lambda=9", "adaptation.alpha_initial=1.4"]
    assert cli([*argv, "--key-file", str(key_file), *bus]) == 2
    assert error_lines(capsys) == [
        "ecu-runtime cal: error: adaptation.alpha_initial = 1.4: "
        "must be within [alpha_min, alpha_max] = [0.6, 1.1]",
        "ecu-runtime cal: error: references.open_loop_lambda = 9: must be < 3",
    ]
    assert stack.service.working.references.open_loop_lambda == 1.3
    assert stack.audit.entries() == []  # the ECU never saw a request


def test_cal_set_validates_against_the_values_the_ecu_runs_not_the_file(
    calibration, tmp_path, key_file, capsys
):
    running = with_updates(calibration, {"adaptation.alpha_max": 1.6})  # the file still says 1.1
    stack = make_stack(calibration, tmp_path, working=running)
    channel = unique_channel()
    options = ["--timeout", "10", "--key-file", str(key_file), "--interface", "virtual", "--channel", channel]
    try:
        with served(stack.slave, channel):
            assert cli(["cal", "set", "adaptation.alpha_initial=1.4", *options]) == 0
            capsys.readouterr()
            assert cli(["cal", "set", "adaptation.alpha_max=1.2", *options]) == 2
    finally:
        stack.service.close()
    assert (
        "alpha_initial = 1.4: must be within [alpha_min, alpha_max] = [0.6, 1.2]" in capsys.readouterr().err
    )
    assert (stack.service.working.adaptation.alpha_initial, stack.service.working.adaptation.alpha_max) == (
        1.4,
        1.6,
    )


def test_cal_set_prints_the_ecus_own_reason_for_a_refusal_the_model_cannot_foresee(ecu, key_file, capsys):
    stack, bus = ecu
    negative = "[[-1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 0], [0, 0, 0, -1.0]]"  # the model allows it
    options = ["--timeout", "10", "--key-file", str(key_file), *bus]
    assert cli(["cal", "set", f"lqg.Q={negative}", *options]) == 2
    assert error_lines(capsys) == [
        "ecu-runtime cal: error: lqg.Q: ERR_OUT_OF_RANGE: gain design refused: "
        "LQ-integral loop is not stable: spectral radius 1.1050 ≥ 1"
    ]
    assert cli(["cal", "set", "plant.sample_time_s=0.02", *options]) == 2
    assert error_lines(capsys) == [
        "ecu-runtime cal: error: plant.sample_time_s: ERR_WRITE_PROTECTED: plant.sample_time_s is read-only: "
        "the executive's period is fixed when the runtime starts"
    ]
    assert stack.service.working.lqg.Q == stack.service.reference.lqg.Q
    assert stack.service.working.plant.sample_time_s == 0.025
    assert [entry["outcome"] for entry in stack.audit.entries()] == ["refused"]


def test_cal_set_without_key_file_is_refused(ecu, capsys):
    _, bus = ecu
    assert cli(["cal", "set", "references.open_loop_lambda=1.25", *bus]) == 2
    assert "needs --key-file" in capsys.readouterr().err


def test_cal_with_another_image_is_refused(ecu, calibration, tmp_path, capsys):
    _, bus = ecu
    other = with_updates(
        calibration, {"adaptation.schedule_lambda_error": [0.01], "adaptation.schedule_gain": [1e-4, 2e-4]}
    )
    path = tmp_path / "other.toml"
    path.write_text(toml_text(other))
    assert cli(["cal", "list", "--calibration", str(path), *bus]) == 2
    assert "the ECU runs image" in capsys.readouterr().err


def test_cal_list_shows_every_parameter_with_its_unit(ecu, capsys):
    stack, bus = ecu
    assert cli(["cal", "list", *bus]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(stack.layout.parameters)
    assert any(line.startswith("plant.tau1_s") and line.endswith("0.08 s") for line in lines)
