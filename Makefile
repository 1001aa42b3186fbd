# Convenience targets; the scripts are the source of truth.
.PHONY: setup test main bench bench-full
setup:
	bash scripts/setup.sh
test:
	bash scripts/test.sh
main:
	bash scripts/main-job.sh
bench:
	.venv/bin/python bench/run_all.py
bench-full:
	.venv/bin/python bench/run_all.py --full
