"""The MAVLink vehicle: the truth AUV behind an ArduSub-like autopilot face (:mod:`.autopilot`),
its subcommands ``run``, ``demo`` and ``bench-loop`` (:mod:`.cli`) and its truth log
(:mod:`.truthlog`)."""
