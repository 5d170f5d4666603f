# Convenience targets; each one is a thin wrapper around a script in scripts/.
PY := .venv/bin/python

.PHONY: all venv test lint ci demo extension wheels-manifest docs-images clean

all: test

venv:
	./scripts/bootstrap.sh

test:
	./scripts/test.sh -q

lint: venv
	.venv/bin/ruff check .

ci:
	./.ci/run

demo:
	./scripts/demo.sh

# Per-platform extension zips in dist/ (downloads the bundled wheels into wheels/).
extension: venv
	$(PY) scripts/build_extension.py

# Rewrite blender_manifest.toml's wheels list after changing the pins.
wheels-manifest: venv
	$(PY) scripts/build_extension.py --update-manifest

docs-images: venv
	$(PY) scripts/make_docs_images.py

# Build outputs only (never sources, never .venv).
clean:
	rm -rf build dist out
