"""The shared-memory exchange: latest value wins, versions, attach by name."""

from __future__ import annotations

import numpy as np

from server.control.exchange import IN_SIZE, Exchange


def test_seqlock_round_trip_and_attach_by_name():
    ex = Exchange.create()
    try:
        other = Exchange.attach(ex.names)
        v = np.arange(IN_SIZE, dtype=float)
        ex.input.write(v)
        np.testing.assert_array_equal(other.input.read(), v)
        ex.input.write(v * 2)  # the newest value wins; nothing queues
        np.testing.assert_array_equal(other.input.read(), v * 2)
        assert other.input.version % 2 == 0
        other.close()
    finally:
        ex.close()


def test_a_read_during_a_write_is_retried_not_torn():
    ex = Exchange.create()
    try:
        a = ex.input._a
        a[0] = 3.0  # a writer is half way (odd counter)
        assert ex.input.read(tries=10) is None  # the reader keeps its previous value
        a[0] = 4.0
        assert ex.input.read() is not None
    finally:
        ex.close()


def test_modes_are_versioned_documents():
    ex = Exchange.create()
    try:
        assert ex.read_modes() is None
        v1 = ex.publish_modes({"upper": {"role": "teleop"}})
        v2 = ex.publish_modes({"upper": {"role": "hold"}, "note": "x" * 100})
        assert v2 == v1 + 1 == ex.modes_version()
        version, doc = ex.read_modes()
        assert version == v2 and doc["upper"]["role"] == "hold"
        # a shorter document after a longer one is not polluted by the old bytes
        ex.publish_modes({"a": 1})
        assert ex.read_modes()[1] == {"a": 1}
    finally:
        ex.close()


def test_the_recording_ring_hands_over_every_row_across_the_wrap():
    from server.control.exchange import RING_ROW, RING_SLOTS

    ex = Exchange.create()
    try:
        reader = Exchange.attach(ex.names)
        rows = np.arange(3 * RING_SLOTS, dtype=float)[:, None] * np.ones(RING_ROW)
        got, read = [], 0
        for k in range(len(rows)):
            ex.ring_push(k, rows[k])
            if k % 5000 == 4999 or k == len(rows) - 1:  # the reader catches up now and then
                n = reader.ring_count()
                got.append(reader.ring_read(read, n))
                read = n
        np.testing.assert_array_equal(np.vstack(got), rows)
        ex.ring_reset()
        assert reader.ring_count() == 0
        reader.close()
    finally:
        ex.close()


def test_a_writer_killed_mid_write_does_not_blind_its_successor():
    # kill -9 of the control process can land between the two counter bumps: the
    # counter stays odd.  The next process's writes must still be readable.
    ex = Exchange.create()
    try:
        v = np.arange(IN_SIZE, dtype=float)
        ex.input.write(v)
        ex.input._a[0] += 1.0  # the old writer died here, half way
        ex.input.write(v * 3)  # the new one
        np.testing.assert_array_equal(ex.input.read(tries=10), v * 3)
        ex.input.write_at(0, 42.0)
        assert ex.input.read(tries=10)[0] == 42.0 and ex.input.version % 2 == 0
    finally:
        ex.close()
