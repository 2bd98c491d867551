"""The MCAP log: StepRecord -> packed values (:mod:`.packing`) -> Foxglove topics (:mod:`.topics`),
written by a child process behind a bounded queue (:mod:`.writer`, :mod:`.engine`), the pinned
Foxglove schemas (:mod:`.schemas`) and the reader behind ``companion inspect`` (:mod:`.inspect`).
It reads the Pilot's records; the Pilot never imports it."""
