"""The main job on its embedded tiny default: collect Meta-World demonstrations, train a tiny VLA on them, evaluate
it closed-loop on held-out goals beside the scripted expert and a random policy.

    python vla_scripts/quickstart.py [--out quickstart_out] [--serve | --policy-url URL] [--quick] [--seed S]
        [--head tokens|fast|tokens-parallel|l1|flow --action-chunk K --execute-steps E] [--[no-]wrist] [--[no-]proprio] [--image-aug]
        [--episodes-per-task N] [--task-episodes TASK=N ...] [--action-noise SIGMA]

All flags: ``--help``. The job itself reads top to bottom in prismatic/eval/metaworld/quickstart.py (also
``python -m prismatic.eval.metaworld.quickstart``).
"""

from prismatic.eval.metaworld.quickstart import main

if __name__ == "__main__":
    main()
