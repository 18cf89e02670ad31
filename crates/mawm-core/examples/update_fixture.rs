//! Prints the update reference record (`tests/reference/update.rs`) as JSON.
//!
//! The fixtures `tests/fixtures/update_reference_{tiny,small}.json` were written with this
//! program at commit 44b8d5b (before the speed work), in a worktree:
//! ```sh
//! git worktree add /tmp/base 44b8d5b && ln -s "$PWD/.venv" /tmp/base/.venv
//! mkdir -p /tmp/base/crates/mawm-core/tests/reference
//! cp crates/mawm-core/examples/update_fixture.rs /tmp/base/crates/mawm-core/examples/
//! cp crates/mawm-core/tests/reference/update.rs /tmp/base/crates/mawm-core/tests/reference/
//! (cd /tmp/base && cargo run --release -p mawm-core --example update_fixture -- tiny) \
//!     > crates/mawm-core/tests/fixtures/update_reference_tiny.json
//! ```

#[path = "../tests/reference/update.rs"]
mod update;

fn main() {
    let preset: mawm_core::config::Preset = std::env::args()
        .nth(1)
        .unwrap_or_else(|| "tiny".into())
        .parse()
        .expect("preset: paper, small or tiny");
    println!("{}", update::compute(preset));
}
