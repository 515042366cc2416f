"""Child process of the SIGKILL test: records a synthetic session in real time until killed."""

import sys
import time

import numpy as np

from tests.tracking.sources.test_recorder import RATE, T0, Fused, sample_frames
from tracking.sources.recorder import SessionRecorder


def main(path: str) -> None:
    rec = SessionRecorder(path)
    rec.marker(T0, "exercise start")
    i = 0
    while True:
        t = T0 + i / RATE
        for f in sample_frames(i):
            rec.record_sensor(f)
        rec.record_fused(Fused(t, sample_frames(i)[0].positions, np.full(25, 0.01), np.zeros(25), np.ones(25)))
        rec.record_headset(t, np.array([1.0, 0.0, 0.0, 0.0]))
        print(i, flush=True)
        i += 1
        time.sleep(1.0 / RATE)


if __name__ == "__main__":
    main(sys.argv[1])
