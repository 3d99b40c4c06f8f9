"""LIBERO evaluation with the OpenVLA release's protocol (and OpenVLA-OFT's inputs and chunks for models that take
them): suites and environments (:mod:`.suites`), observation and action processing (:mod:`.preprocess`), the policy
protocol and its settings (:mod:`.policy`), one episode (:mod:`.rollout`), resumable records and Wilson intervals
(:mod:`.results`) and a suite's evaluation (:mod:`.evaluate`). LIBERO itself is imported only when an environment
or a suite is built (``pip install -e ".[libero]"``)."""
