# The two commands a user needs (see README.md): `make train` and `make test`.
# Both run the idempotent set-up first (a project-local .venv with pinned packages).
.PHONY: setup train test bench info fmt clean-venv

ARGS ?=

setup:
	@bash scripts/setup.sh

train: setup
	cargo run --release -p mawm-cli -- train $(ARGS)

test: setup
	cargo test --workspace

bench: setup
	cargo bench --workspace

info: setup
	cargo run --release -p mawm-cli -- info $(ARGS)

fmt:
	cargo fmt --all

clean-venv:
	rm -rf .venv
