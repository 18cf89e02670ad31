# The two commands a user needs (see README.md): `make train` and `make test`.
# Both run the idempotent set-up first (a project-local .venv with pinned packages).
.PHONY: setup setup-ray train test bench info fmt clean-venv

ARGS ?=

setup:
	@bash scripts/setup.sh

# The optional Ray executor of `mawm study run --executor ray` (pinned python/requirements-ray.txt).
setup-ray: setup
	@bash scripts/setup-ray.sh

train: setup
	cargo run --release -p mawm-cli -- train $(ARGS)

# The suite tests the Ray executor too, so it adds the Ray extra; MAWM_REQUIRE_RAY makes a
# missing Ray a failure there instead of a skipped test. Then the CLI without the Python bridge
# (--no-default-features) must build and train a Rust environment, and mawm-core must build and run
# as a dependency of a crate outside the workspace (examples/embed).
test: setup-ray
	cargo fmt --all --check
	MAWM_REQUIRE_RAY=1 cargo test --workspace
	bash scripts/check-no-python.sh
	bash scripts/check-embed.sh

bench: setup
	cargo bench --workspace

info: setup
	cargo run --release -p mawm-cli -- info $(ARGS)

fmt:
	cargo fmt --all

clean-venv:
	rm -rf .venv
