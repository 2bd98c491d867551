"""The paper's Monte Carlo experiments: experiment files, the sweep over them, its metrics and
its report (tables, figures); ``simbridge sweep`` is :mod:`.cli`."""
