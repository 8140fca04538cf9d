"""Wire-level tests: the exact bytes each driver sends, through pyserial and the simulated back-ends."""

import numpy as np
import pytest

from drivers import bridge_wire as wire
from drivers.adxl345 import Adxl345
from drivers.errors import InstrumentError, SetpointError
from drivers.funcgen import ScpiInstrument
from drivers.relay import UsbRelay, command_bytes
from drivers.sim.bench import SimBench, register, unregister
from drivers.sim.clock import SimClock


@pytest.fixture
def sim():
    bench = SimBench("wire", clock=SimClock(20))
    register(bench)
    yield bench
    unregister("wire")


def tx(port):
    return [d for k, d in port.wire_log if k == "tx"]


def test_relay_on_off_and_status_bytes(sim):
    relay = UsbRelay("simrelay://wire?readback=1", readback=True)
    relay.energise()
    relay.release()
    assert tx(relay.port) == [
        bytes.fromhex("A0 01 01 A2"),
        bytes.fromhex("A0 01 02 A3"),
        bytes.fromhex("A0 01 00 A1"),
        bytes.fromhex("A0 01 02 A3"),
    ]
    assert [d for k, d in relay.port.wire_log if k == "rx"] == [
        bytes.fromhex("A0 01 01 A2"),
        bytes.fromhex("A0 01 00 A1"),
    ]
    assert command_bytes(2, 1) == bytes.fromhex("A0 02 01 A3")


def test_relay_without_readback_sends_only_the_command(sim):
    relay = UsbRelay("simrelay://wire")
    relay.energise()
    assert tx(relay.port) == [bytes.fromhex("A0 01 01 A2")]
    assert sim.coil
    sim.clock.sleep(0.02)  # past the operate time and the bounce
    assert sim.contact_at(sim.clock.now()) == "NO"


def test_relay_contacts_open_then_bounce_within_operate_time(sim):
    sim.relay_command(True)
    t0 = sim.relay_log[-1][0]
    rp = sim.relay_params
    ts = np.linspace(t0, t0 + rp.operate_s + rp.bounce_s + 1e-3, 4000)
    contacts = [sim.contact_at(t) for t in ts]
    assert contacts[0] == "NC" and contacts[-1] == "NO"
    first_no = ts[contacts.index("NO")]
    assert first_no - t0 == pytest.approx(rp.operate_s, abs=1e-5) and first_no - t0 <= 10e-3
    changes = sum(1 for a, b in zip(contacts, contacts[1:], strict=False) if a != b)
    assert changes >= 4  # break, make, at least one bounce open and re-close


def test_relay_at_wrong_baud_rate_does_not_switch(sim):
    relay = UsbRelay("simrelay://wire")
    relay.port.baudrate = 115200
    relay.energise()
    assert not sim.coil


def test_adxl345_bring_up_register_writes(sim):
    acc = Adxl345("simadxl://wire", clock=sim.clock)
    acc.bring_up()
    lines = [d for d in tx(acc.port)]
    writes = [x.decode().strip() for x in lines if x.startswith(b"W ")]
    assert writes == ["W 2D 00", "W 2C 0F", "W 31 0A", "W 38 90", "W 2D 08"]
    assert lines[:3] == [b"S 0\n", b"?\n", b"R 00 1\n"]
    # every write is verified by reading the register back
    assert [x for x in lines if x.startswith(b"R ")][1:] == [
        b"R 2D 1\n",
        b"R 2C 1\n",
        b"R 31 1\n",
        b"R 38 1\n",
        b"R 2D 1\n",
    ]
    assert acc.clip_g == pytest.approx((-2048 * 0.0039, 2047 * 0.0039))


def test_adxl345_wrong_devid_refused(sim):
    acc = Adxl345("simadxl://wire?devid=0xE6", clock=sim.clock)
    with pytest.raises(InstrumentError, match="accelerometer: DEVID reads 0xE6, an ADXL345 reads 0xE5"):
        acc.bring_up()


def test_stream_frames_decode_with_sequence_and_crc(sim):
    acc = Adxl345("simadxl://wire", clock=sim.clock)
    acc.bring_up()
    acc.start_stream()
    seqs, n = [], 0
    while n < 1600:
        block = acc.read_block()
        seqs.append(block.seq)
        n += len(block.seq)
        # a sample is never stamped later than its arrival, and arrives within a few polls of it
        assert np.all(block.t <= block.t_arrival + 1e-9)
    seq = np.concatenate(seqs)
    assert seq[0] == 0 and np.all(np.diff(seq) == 1)
    assert acc.frames_corrupt == 0 and acc.samples_lost_line == 0


def test_crc8_check_value_and_frame_layout():
    assert wire.crc8(b"123456789") == 0xF4  # the CRC-8 (poly 0x07) check value
    raw = wire.encode_frames(
        np.array([7], np.uint32), np.array([[1, -2, 256]], np.int16), np.array([1], np.uint8)
    )
    assert raw[:13] == bytes.fromhex("A5 5A 07 00 00 00 01 00 FE FF 00 01 01")
    assert raw[13] == wire.crc8(raw[2:13])


def test_scpi_setting_followed_by_error_queue_check(sim):
    inst = ScpiInstrument("simscpi://wire?slot=1", name="generator 1")
    ch = inst.channel(1, name="generator 1")
    inst.port.wire_log.clear()
    ch.set_sine(125.0, 1.0)
    ch.output(True)
    assert tx(inst.port) == [
        b"SOUR1:FREQ 125\n",
        b"SOUR1:VOLT 1\n",
        b"SYST:ERR?\n",
        b"OUTP1 1\n",
        b"SYST:ERR?\n",
    ]
    assert sim.generators[1].f_hz == 125.0 and sim.generators[1].on


def test_scpi_opening_dialogue(sim):
    inst = ScpiInstrument("simscpi://wire?slot=1", name="generator 1")
    inst.channel(1)
    assert tx(inst.port) == [
        b"*IDN?\n",
        b"*CLS\n",
        b"SOUR1:FUNC SIN\n",
        b"SOUR1:VOLT:UNIT VPP\n",
        b"OUTP1:LOAD INF\n",
        b"SYST:ERR?\n",
    ]
    assert inst.idn.startswith("Keysight Technologies,33522B")


def test_scpi_rigol_dialect(sim):
    inst = ScpiInstrument("simscpi://wire?slot=2&dialect=rigol", dialect="rigol", name="generator 2")
    ch = inst.channel(1, name="generator 2")
    inst.port.wire_log.clear()
    ch.set_sine(78.0, 2.5)
    ch.output(True)
    assert tx(inst.port) == [b":SOUR1:APPL:SIN 78,2.5,0,0\n", b"SYST:ERR?\n", b":OUTP1 ON\n", b"SYST:ERR?\n"]
    assert (sim.generators[2].f_hz, sim.generators[2].vpp, sim.generators[2].on) == (78.0, 2.5, True)


def test_scpi_error_from_the_instrument_is_raised_with_the_command(sim):
    inst = ScpiInstrument("simscpi://wire?slot=1", name="generator 1")
    with pytest.raises(
        InstrumentError, match=r"generator 1: refused 'SOUR1:VOLT 50'.*-222,\"Data out of range\""
    ):
        inst.checked("SOUR1:VOLT 50")
    assert inst.errors() == []  # the queue was drained


def test_invalid_setpoints_refused_before_anything_is_sent(sim):
    inst = ScpiInstrument("simscpi://wire?slot=1", name="generator 1")
    ch = inst.channel(1, name="generator 1")
    inst.port.wire_log.clear()
    for f, v, match in (
        (-5.0, 1.0, "frequency -5.0 Hz refused"),
        (125.0, 7.0, "above|allowed 0.001..5 Vpp"),
        (float("nan"), 1.0, "frequency nan"),
    ):
        with pytest.raises(SetpointError, match=match):
            ch.set_sine(f, v)
    assert tx(inst.port) == []
