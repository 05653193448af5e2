# The two commands of the README: `make demo` (set up + main job) and `make test` (set up + tests).
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
export MUJOCO_GL ?= egl
# The CPU build on the project's machines; elsewhere e.g. TORCH="torch --index-url https://download.pytorch.org/whl/cpu"
TORCH ?= torch==2.13.0

.PHONY: setup demo test docs figures lint typecheck format benchmark-speed benchmark-learning clean

$(BIN)/.installed: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first: a bare `torch` requirement would pull a CUDA build of several GB (TORCH="torch --index-url ...")
	$(BIN)/python -m pip install --quiet $(TORCH)
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $@

setup: $(BIN)/.installed

demo: setup
	$(BIN)/python -m sb3_policy_shaping sweep --scale demo --output demo_runs --tensorboard-log demo_runs/tensorboard

test: setup
	$(BIN)/python -m pytest -q

# The documentation site, warnings as errors (the test suite builds it too: tests/test_docs.py)
docs: setup
	$(BIN)/python -m sphinx -W --keep-going -b html docs docs/_build/html
	@echo "open docs/_build/html/index.html"

# The images of the README and the docs: the label-efficiency figure drawn again from its results file, the
# teaching page's screenshots from the browser tests (Figure 3 is shown from benchmarks/results/paper_sweep_report/,
# which `sb3-policy-shaping report` writes from a sweep's runs)
figures: setup
	cd benchmarks && ../$(BIN)/python feedback_efficiency.py --plot-from results/feedback_efficiency.jsonl \
		--plot ../docs/images/feedback_efficiency.png
	SB3PS_SCREENSHOT=docs/images/teach_page.png SB3PS_ASKS_SCREENSHOT=docs/images/teach_page_asks.png \
		SB3PS_CARTPOLE_SCREENSHOT=docs/images/teach_page_cartpole.png SB3PS_END_SCREENSHOT=docs/images/teach_page_end.png \
		$(BIN)/python -m pytest -q \
		tests/test_human_page.py::test_a_person_teaches_through_the_page \
		tests/test_human_page.py::test_the_page_explains_the_task_and_ends_with_where_things_were_saved \
		tests/test_human_page.py::test_cartpole_page_says_the_arrows_mean_right_and_wrong \
		tests/test_human_queries.py::test_random_queries_are_marked_on_the_page_within_the_budget

lint: setup
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# (the test suite runs it too: tests/test_typing.py)
typecheck: setup
	$(BIN)/mypy

format: setup
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

benchmark-speed: setup
	$(BIN)/python benchmarks/speed.py

benchmark-learning: setup
	$(BIN)/python benchmarks/learning.py

clean:
	rm -rf $(VENV) runs/ demo_runs/ .pytest_cache .mypy_cache docs/_build
