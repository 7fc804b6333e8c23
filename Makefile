# Two commands on a fresh machine (Python 3 with venv and pip, and make):
#   make run    set up .venv, install the package, run the whole study into outputs/
#   make test   set up .venv, install the package with its test tools, run the tests
PYTHON ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint typecheck format docs bench gallery notebook clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/flexarm run all --out outputs

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

# mypy on the package as installed: diagrams/ is flexarm_drake.diagrams, which mypy cannot
# see from the source tree (it ignores setuptools' package-dir), so it checks a tree of
# links under build/ and reports the errors under their source paths.
TYPECHECK := build/typecheck
typecheck: $(STAMP)
	rm -rf $(TYPECHECK) && mkdir -p $(TYPECHECK)
	cp -rs $(CURDIR)/flexarm_drake $(TYPECHECK)/
	ln -s $(CURDIR)/diagrams $(TYPECHECK)/flexarm_drake/diagrams
	$(BIN)/mypy $(TYPECHECK)/flexarm_drake > $(TYPECHECK).log; status=$$?; \
	sed -e 's|^$(TYPECHECK)/flexarm_drake/diagrams/|diagrams/|' -e 's|^$(TYPECHECK)/||' \
		$(TYPECHECK).log; exit $$status

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

# The API reference and the pages of docs/ (docs/conf.py), offline, into site/; any
# warning (a dangling reference in a docstring among them) fails it.
docs: $(STAMP)
	$(BIN)/sphinx-build -b html -E -W --keep-going -q -d build/doctrees docs site

# Every benchmark script; docs/benchmarks.md says what each measures.
bench: $(STAMP)
	for script in benchmarks/bench_*.py; do $(BIN)/python $$script || exit 1; done

# Refresh the README's gallery (docs/gallery/) from the last `make run`.
GALLERY := task0/free_response.png task1/armijo_iteration_2.png task2/states.png \
	task2/input.png task2/grad_norm.png task3/tracking_x0_perturbation_0.4.png \
	task3/tracking_errors.png task4/tracking_saturated_x0_perturbation_0.4.png \
	task4/solve_times.png task5/lqr_tracking.gif task5/lqr_tracking_frames.png
gallery:
	mkdir -p docs/gallery
	for file in $(GALLERY); do cp outputs/$$file docs/gallery/$$(echo $$file | tr / _) || exit 1; done

# Install the [notebook] extra (JupyterLab), then open the notebook tour in it.
notebook: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev,notebook]'
	$(BIN)/jupyter lab $(if $(filter 0,$(shell id -u)),--allow-root) notebooks/tour.ipynb

clean:
	rm -rf $(VENV) build site *.egg-info .pytest_cache .ruff_cache .mypy_cache
