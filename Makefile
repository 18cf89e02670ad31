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

# The suite tests the Ray executor too, so it adds the Ray extra; MAWM_REQUIRE_RAY makes a
# missing Ray a failure there instead of a skipped test. Then the CLI without the Python bridge
# (--no-default-features) must build and train a Rust environment, and mawm-core must build and run
# as a dependency of a crate outside the workspace (examples/embed). Lints first: formatting,
# clippy and the libraries' docs, all with warnings denied.
test: setup-ray setup-tensorboard lint
	MAWM_REQUIRE_RAY=1 MAWM_REQUIRE_TENSORBOARD=1 cargo test --workspace
	bash scripts/check-no-python.sh
	bash scripts/check-embed.sh

lint: setup
	cargo fmt --all --check
	cargo clippy --workspace --all-targets -- -D warnings
	RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --lib

bench: setup
	cargo bench --workspace

info: setup
	cargo run --release -p mawm-cli -- info $(ARGS)

fmt:
	cargo fmt --all

clean-venv:
	rm -rf .venv
