"""The paper's own numbers (Tables I-IV), for orderings only: a different simulator and task build."""

COSTS = ("rbf", "dtw-rbf", "lambda-rbf", "mlp", "lambda-mlp")

#: Table I (test time): Place mean final distance in cm, PegHole success %, mean (std) over seeds.
TEST_TIME = {
    "TIRL-Place": {
        "rbf": (4.08, 0.47),
        "dtw-rbf": (5.88, 0.25),
        "lambda-rbf": (1.08, 0.59),
        "mlp": (4.10, 0.02),
        "lambda-mlp": (0.96, 0.08),
    },
    "TIRL-PegHole": {
        "rbf": (22.22, 0.31),
        "dtw-rbf": (25.1, 0.83),
        "lambda-rbf": (59.33, 0.63),
        "mlp": (32.45, 8.45),
        "lambda-mlp": (70.22, 0.89),
    },
}
#: Table II (train time); the paper has no DTW-RBF column there.
TRAIN_TIME = {
    "TIRL-Place": {"rbf": (0.4, 0.0), "lambda-rbf": (0.5, 0.0), "mlp": (3.1, 0.0), "lambda-mlp": (0.9, 0.0)},
    "TIRL-PegHole": {
        "rbf": (100.0, 0.0),
        "lambda-rbf": (100.0, 0.0),
        "mlp": (100.0, 0.0),
        "lambda-mlp": (100.0, 0.0),
    },
}
#: Tables III (PegHole, success %) and IV (Place, cm) by goal bin.
BY_BIN = {
    "TIRL-PegHole": {
        "1": {"rbf": 26.0, "dtw-rbf": 44.0, "lambda-rbf": 86.0, "mlp": 28.0, "lambda-mlp": 78.0},
        "3": {"rbf": 10.67, "dtw-rbf": 15.3, "lambda-rbf": 44.0, "mlp": 30.67, "lambda-mlp": 74.0},
        "5": {"rbf": 39.0, "dtw-rbf": 16.0, "lambda-rbf": 48.0, "mlp": 38.67, "lambda-mlp": 58.67},
    },
    "TIRL-Place": {
        "1": {"rbf": 3.49, "dtw-rbf": 5.58, "lambda-rbf": 0.35, "mlp": 4.08, "lambda-mlp": 0.87},
        "3": {"rbf": 4.13, "dtw-rbf": 5.85, "lambda-rbf": 1.09, "mlp": 4.10, "lambda-mlp": 0.94},
        "5": {"rbf": 4.63, "dtw-rbf": 6.20, "lambda-rbf": 1.79, "mlp": 4.13, "lambda-mlp": 1.07},
    },
}
