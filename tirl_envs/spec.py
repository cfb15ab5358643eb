"""The paper's experimental protocol in numbers, in a module light enough for the CLI's parser to read.

Training contexts a/b/c (``tirl_envs.demos.context_specs``) and the meta-test grid: 5 durations, goals in 3
distance bins, 10 goals per (duration, bin) (``tirl_envs.protocol.test_tasks``).
"""

CONTEXTS = ("a", "b", "c")
PAPER_DURATIONS = (2.0, 3.0, 4.0, 5.0, 6.0)  # s
PAPER_BINS_CM = (1.0, 3.0, 5.0)
PAPER_GOALS_PER_BIN = 10
#: The headroom splits (``tirl_envs.splits``).
SPLITS = ("far-goals", "extreme-durations", "start-poses", "obstacle", "model-mismatch")
#: The splits of one task only (the others are on every env).
SPLIT_TASKS = {"obstacle": "place"}
