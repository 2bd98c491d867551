"""The simulation: scenarios with seeded common-random-number streams (:mod:`.scenario`), the
truth vehicle of eq. 32-33 (:mod:`.physics`) and the in-process episode loop shared by every
runner (:mod:`.episode`). No MAVLink and no experiment bookkeeping here."""
