use mawm_core::rng::Rng;
use mawm_core::{ActionSpace, Agent, Config, Preset, WorldModel};
use std::time::Instant;
use tch::{Device, Kind, Tensor};
fn t(name: &str, n: usize, f: &mut dyn FnMut()) {
    for _ in 0..20 {
        f();
    }
    let s = Instant::now();
    for _ in 0..n {
        f();
    }
    println!(
        "{name:36} {:8.1} us",
        s.elapsed().as_secs_f64() / n as f64 * 1e6
    );
}
fn main() {
    mawm_core::runtime::tune_allocator();
    let preset: Preset = std::env::args()
        .nth(1)
        .unwrap_or("tiny".into())
        .parse()
        .unwrap();
    if let Some(th) = std::env::args().nth(2) {
        tch::set_num_threads(th.parse().unwrap());
    }
    let cfg = Config::preset(preset);
    let agent = Agent::new(&cfg, &ActionSpace::Discrete { n: 6 }, Device::Cpu, 0).unwrap();
    let frame = Tensor::randint(256, [1, 3, 64, 64], (Kind::Uint8, Device::Cpu));
    let mut rng = Rng::new(0);
    let (_, carry) = agent.act(&frame, &[true], None, true, &mut rng);
    let n = 300;
    tch::no_grad(|| {
        t("act", n, &mut || {
            let _ = agent.act(&frame, &[false], Some(&carry), true, &mut rng);
        });
        let x = WorldModel::preprocess(&frame);
        t("encoder", n, &mut || {
            let _ = agent.wm.encoder.forward(&x);
        });
        let e = agent.wm.encoder.forward(&x);
        t("filter_step", n, &mut || {
            let _ = agent
                .wm
                .rssm
                .filter_step(&carry.state, &carry.action, &e, &mut rng);
        });
        let f = carry.state.feat();
        t("actor policy", n, &mut || {
            let _ = agent.ac.actor.policy(&f);
        });
    });
}
