import os
import threading

import numpy as np
import pytest

from drone_link.onboard.step_times import StepTimes
from drone_link.transport.session import enable_realtime


def test_step_times_keep_the_last_steps_oldest_first_in_preallocated_rows():
    st = StepTimes(capacity=4)
    buf = st.ms
    for k in range(6):  # stage k: 1 ms each; reference / solve reported by the controller
        t = 10.0 * k
        st.record(t, t + 0.001, t + 0.002, t + 0.003, t + 0.004 + k * 1e-3, t + 0.005 + k * 1e-3, 0.1 * k, 0.2 * k)
    rows = st.rows()
    assert st.ms is buf and rows.shape == (4, len(StepTimes.STAGES))  # no reallocation, only the last four
    assert np.allclose(rows[:, 5], [0.2, 0.3, 0.4, 0.5])  # steps 2..5, oldest first
    assert np.allclose(rows[:, 3], [3.0, 4.0, 5.0, 6.0])  # control = write start - control start
    assert np.allclose(rows[:, 0], 1.0, atol=1e-6)


@pytest.mark.realtime
def test_thread_only_realtime_leaves_the_other_threads_alone():
    other_id = []
    ready, done = threading.Event(), threading.Event()

    def other():
        other_id.append(threading.get_native_id())
        ready.set()
        done.wait(5)

    th = threading.Thread(target=other)
    th.start()
    ready.wait(5)
    how = enable_realtime(5, thread_only=True)
    try:
        if "not available" in how:
            pytest.skip(how)
        assert os.sched_getscheduler(threading.get_native_id()) == os.SCHED_FIFO
        assert os.sched_getscheduler(other_id[0]) == os.SCHED_OTHER
    finally:
        os.sched_setscheduler(threading.get_native_id(), os.SCHED_OTHER, os.sched_param(0))
        done.set()
        th.join(5)
