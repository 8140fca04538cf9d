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


def _bare_parser():
    acc = Adxl345.__new__(Adxl345)  # the frame parser without a port
    acc.odr_hz, acc._t0, acc._last_seq, acc._buf = 3200.0, 0.0, None, bytearray()
    acc.frames_ok = acc.frames_corrupt = acc.samples_lost_line = acc.samples_lost_overflow = acc.overflows = 0
    return acc


def test_parser_resynchronises_after_junk_and_a_damaged_sync():
    n = 40
    xyz = np.tile(np.array([[1, 2, 3]], np.int16), (n, 1))
    raw = bytearray(wire.encode_frames(np.arange(n, dtype=np.uint32), xyz, np.zeros(n, np.uint8)))
    raw[10 * 14] = 0x00  # frame 10 loses its sync byte
    raw[20 * 14 : 20 * 14] = b"\x01\xa5\x02\x03"  # junk (with a lone A5) before frame 20
    acc = _bare_parser()
    acc._buf += raw[:300]  # arrives in two pieces, split inside a frame
    b1 = acc._parse(1.0)
    acc._buf += raw[300:]
    b2 = acc._parse(2.0)
    seq = np.concatenate([b1.seq, b2.seq])
    marks = np.concatenate([b1.marks, b2.marks])
    assert list(seq) == [k for k in range(n) if k != 10]
    assert acc.samples_lost_line == 1 and acc.frames_corrupt >= 1
    assert marks[list(seq).index(11)] & 1 and marks.sum() == 1  # only the sample after the loss is marked
    assert np.allclose(np.concatenate([b1.g, b2.g]), xyz[: n - 1] * 0.0039)


def test_parser_marks_fifo_overflow_and_counts_lost_samples():
    seq = np.array([0, 1, 2, 50, 51], np.uint32)
    flags = np.array([0, 0, 0, wire.FLAG_OVERFLOW, 0], np.uint8)
    acc = _bare_parser()
    acc._buf += wire.encode_frames(seq, np.zeros((5, 3), np.int16), flags)
    b = acc._parse(0.1)
    assert acc.samples_lost_overflow == 47 and acc.overflows == 1 and acc.samples_lost_line == 0
    assert list(b.marks) == [0, 0, 0, 2, 0]
    assert b.t[3] - b.t[2] == pytest.approx(48 / 3200.0)  # times follow the counter across the loss


def test_url_fault_options_unplug_and_unknown_option(sim):
    relay = UsbRelay("simrelay://wire?drop_after=0.05")
    relay.energise()
    sim.clock.sleep(0.06)
    with pytest.raises(
        InstrumentError,
        match=r"relay: writing a0 01 00 a1 on simrelay://wire\?drop_after=0.05 "
        r"failed: .*device disconnected",
    ):
        relay.release()
    assert not sim.coil  # a module that loses USB power drops its coil
    with pytest.raises(InstrumentError, match=r"relay: cannot open .*option 'bogus' unknown; allowed: "):
        UsbRelay("simrelay://wire?bogus=1")
    with pytest.raises(InstrumentError, match=r"no simulated bench named 'nowhere'"):
        UsbRelay("simrelay://nowhere")
