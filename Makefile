# The two commands a user needs (see README.md): `make train` and `make test`.
# Both run the idempotent set-up first (a project-local .venv with pinned packages).
.PHONY: setup setup-ray setup-tensorboard train test lint bench info fmt clean-venv

ARGS ?=

setup:
	@bash scripts/setup.sh

# The optional Ray executor of `mawm study run --executor ray` (pinned python/requirements-ray.txt).
setup-ray: setup
	@bash scripts/setup-extra.sh ray

# TensorBoard's reader, which the TensorBoard test checks mawm's event files with.
setup-tensorboard: setup
	@bash scripts/setup-extra.sh tensorboard

train: setup
	cargo run --release -p mawm-cli -- train $(ARGS)

# The whole suite: lints (formatting, clippy, the libraries' docs, warnings denied), every test
# (with the Ray and TensorBoard extras; MAWM_REQUIRE_RAY and MAWM_REQUIRE_TENSORBOARD make a
# missing one a failure instead of a skipped test), the CLI without the Python bridge
# (--no-default-features) building and training a Rust environment, and mawm-core building and
# running as a dependency of a crate outside the workspace (examples/embed). scripts/test.sh runs
# the minutes-long dot learning test beside the rest, so that both cores stay busy.
test:
	@bash scripts/test.sh

lint: setup
	@bash scripts/lint.sh

bench: setup
	cargo bench --workspace

info: setup
	cargo run --release -p mawm-cli -- info $(ARGS)

fmt:
	cargo fmt --all

clean-venv:
	rm -rf .venv
