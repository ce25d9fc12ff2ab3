"""controller.py: properties that the mutation run's survivors broke (tests/mutation/report.md).

Kept apart from test_controller_cycle.py so that adding them leaves mutmut's earlier verdicts valid
(a new test can only kill more mutants)."""
