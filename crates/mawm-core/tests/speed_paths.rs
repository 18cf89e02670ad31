//! Switching every CPU speed path off computes the same update: the same losses (to float
//! rounding: the fused kernels sum in other orders) from the same seed and batch. Its own
//! process: the switches and the thread count are process-wide.

use mawm_core::agent::Agent;
use mawm_core::config::{Config, Preset};
use mawm_core::env::space::ActionSpace;
use mawm_core::internals::Rng;
use mawm_core::runtime::speed_paths::{is_on, switch_off};
use mawm_core::runtime::SpeedPath;
use mawm_core::world_model::Batch;
use tch::Device;

#[test]
fn an_update_with_every_speed_path_off_computes_the_same_losses() {
    // Two threads, so that the two-core paths apply too.
    mawm_core::runtime::set_threads(2);
    let run = |off: &[SpeedPath]| {
        switch_off(off);
        let cfg = Config::preset(Preset::Tiny);
        let space = ActionSpace::Discrete { n: 3 };
        let mut agent = Agent::new(&cfg, &space, Device::Cpu, 5).expect("agent");
        let batch = Batch::random(4, 16, 3, cfg.wm.image_size, &mut Rng::new(9));
        agent.update(&batch, &mut Rng::new(11)).expect("update")
    };
    let on = run(&[]);
    let off = run(&SpeedPath::ALL);
    assert!(SpeedPath::ALL.iter().all(|p| !is_on(*p)));
    switch_off(&[]);
    assert!(SpeedPath::ALL.iter().all(|p| is_on(*p)));
    let close = |a: f64, b: f64, what: &str| {
        let ok = (a - b).abs() <= 1e-3 * (1.0 + a.abs());
        assert!(ok, "{what}: {a} with the paths, {b} without");
    };
    close(on.wm.total, off.wm.total, "world-model loss");
    close(on.wm.terms.video, off.wm.terms.video, "video loss");
    close(on.wm.terms.motion, off.wm.terms.motion, "motion loss");
    close(on.wm.terms.reward, off.wm.terms.reward, "reward loss");
    close(on.ac.actor_loss, off.ac.actor_loss, "actor loss");
    close(on.ac.critic_loss, off.ac.critic_loss, "critic loss");
}
