"""The bus-log writer's fast .blf path (hil/bench/blf_fast.py) writes the file python-can's
own BLFWriter writes, byte for byte, whatever mix of frames it gets."""

from __future__ import annotations

from pathlib import Path

import can
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.bench.blf_fast import FastBlf
from hil.bench.buslog_writer import _Log


def _frame(ext: bool, arb: int, remote: bool, data: bytes, rx: bool, channel: object,
           error: bool, fd: bool, t: float) -> tuple[object, ...]:
    """A frame tuple in buslog_writer.FIELDS order."""
    if fd:
        data = (data * 8)[:12]
    payload = b"" if remote else data
    return (t, arb if ext else arb & 0x7FF, ext, remote and not error, error, rx, channel,
            len(data) if remote else len(payload), payload, fd, fd, False)


frames = st.lists(
    st.builds(_frame, st.booleans(), st.integers(0, 0x1FFFFFFF), st.booleans(),
              st.binary(max_size=8), st.booleans(),
              st.sampled_from([None, None, None, 0, "vcan1"]),
              st.integers(0, 19).map(lambda k: k == 0), st.integers(0, 19).map(lambda k: k == 0),
              st.floats(0.0, 1e5, allow_nan=False)),
    max_size=300,
).map(lambda fs: [(f[0] + i * 0.001, *f[1:])  # strictly increasing times
                  for i, f in enumerate(sorted(fs, key=lambda f: f[0]))])


def _write(path: Path, batch: list[tuple[object, ...]], fast: bool) -> bytes:
    log = _Log(str(path))
    assert log._fast is not None  # a plain .blf: the fast path is there
    if not fast:
        log._fast = None
    for i in range(0, len(batch), 97):  # in batches, as the pipe brings them
        log.write(batch[i:i + 97])
    assert log.stop() is None
    assert log.error is None and log.frames == len(batch)
    return path.read_bytes()


@settings(max_examples=40, deadline=None)
@given(frames, st.integers(64 * 1024, 256 * 1024))
def test_fast_path_writes_python_cans_file(tmp_path_factory, batch, container) -> None:
    directory = tmp_path_factory.mktemp("blf")
    original = can.BLFWriter.__init__

    def small_containers(self, *args, **kwargs):  # several containers per file, too
        original(self, *args, **kwargs)
        self.max_container_size = container

    can.BLFWriter.__init__ = small_containers
    try:
        fast = _write(directory / "fast.blf", batch, True)
        plain = _write(directory / "plain.blf", batch, False)
    finally:
        can.BLFWriter.__init__ = original
    assert fast == plain
    assert len(list(can.BLFReader(str(directory / "fast.blf")))) == len(batch)


def test_only_a_plain_blf_writer_gets_the_fast_path(tmp_path) -> None:
    class Subclass(can.BLFWriter):
        pass

    asc = can.Logger(str(tmp_path / "x.asc"))
    sub = Subclass(str(tmp_path / "y.blf"))
    try:
        assert FastBlf.of(asc) is None
        assert FastBlf.of(sub) is None
        assert FastBlf.of(None) is None
    finally:
        asc.stop()
        sub.stop()
