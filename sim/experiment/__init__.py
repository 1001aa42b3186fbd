"""The closed-loop experiment (the paper's Table I): modes, runner, table and report."""
