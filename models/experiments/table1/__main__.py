"""``python -m models.experiments.table1``: the ``cbfqp table1`` command
(:func:`models.experiments.table1.cli.main`)."""

from models.experiments.table1.cli import main

if __name__ == "__main__":  # not when a spawned worker imports this module as __mp_main__
    raise SystemExit(main())
