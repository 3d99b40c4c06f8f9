"""A LIBERO number made here: scripted LIBERO-Object demonstrations, a tiny VLA trained on them on the CPU, the
LIBERO harness on the benchmark's stored initial states, beside the scripted expert and a random policy.

    python vla_scripts/libero_quickstart.py [--out libero_out] [--split validation|test] [--episodes-per-task N]
        [--action-noise SIGMA] [--train-steps N] [--workers W] [--quick]

All flags: ``--help``. The job reads top to bottom in prismatic/eval/libero/quickstart.py (also
``python -m prismatic.eval.libero.quickstart``).
"""

from prismatic.eval.libero.quickstart import main

if __name__ == "__main__":
    main()
