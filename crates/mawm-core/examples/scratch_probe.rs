use mawm_core::env::Env;
use mawm_core::synthetic::{DotEnv, DotKind};
use mawm_core::trainer::{frame_tensor, load_agent};
use mawm_core::WorldModel;
use tch::{Device, Kind};
fn main() {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap());
    let mut env = DotEnv::new(DotKind::Dot, 777);
    let space = env.action_space();
    let (agent, _, _) = load_agent(&dir, &space, Device::Cpu).unwrap();
    let f = env.reset(Some(1)).unwrap();
    let x = WorldModel::preprocess(&frame_tensor(&f));
    tch::no_grad(|| {
        let st = agent.wm.encoder.stages(&x);
        for (i, s) in st.iter().enumerate() {
            println!(
                "stage {i}: {:?} |x| mean {:.4} max {:.4}",
                s.size(),
                s.abs().mean(Kind::Float).double_value(&[]),
                s.abs().max().double_value(&[])
            );
        }
    });
    let mut names: Vec<_> = agent
        .vs
        .variables()
        .into_iter()
        .filter(|(n, _)| n.contains("encoder"))
        .collect();
    names.sort_by(|a, b| a.0.cmp(&b.0));
    for (n, t) in names {
        println!(
            "{n}: |w| mean {:.4} max {:.4}",
            t.abs().mean(Kind::Float).double_value(&[]),
            t.abs().max().double_value(&[])
        );
    }
}
