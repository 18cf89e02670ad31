use super::*;
use crate::world_model::losses::AmasRule;

#[test]
fn the_papers_term_subscripts_still_name_the_loss_scales() {
    let base = Config::preset(Preset::Paper);
    let a = base.set("wm.loss.scales.o=0.25").unwrap();
    assert_eq!(a.wm.loss.scales.video, 0.25);
    let b = base
        .merge_toml("[wm.loss.scales]\nm = 0.75\ncont = 0.5\n")
        .unwrap();
    assert_eq!(
        (b.wm.loss.scales.motion, b.wm.loss.scales.cont),
        (0.75, 0.5)
    );
    // Old checkpoints' JSON.
    let mut v = serde_json::to_value(&base).unwrap();
    let scales = v["wm"]["loss"]["scales"].as_object_mut().unwrap();
    let video = scales.remove("video").unwrap();
    scales.insert("o".into(), video);
    assert_eq!(Config::from_json(v).unwrap(), base);
    // The names are the logs' names.
    let names: Vec<String> = serde_json::to_value(base.wm.loss.scales)
        .unwrap()
        .as_object()
        .unwrap()
        .keys()
        .cloned()
        .collect();
    assert_eq!(names, ["cont", "dyn", "motion", "rep", "reward", "video"]);
}

#[test]
fn file_then_overrides_and_errors_name_the_key() {
    let c = Config::preset(Preset::Tiny);
    let c = c
        .merge_toml("[wm.loss]\namas = false\n[train]\nsteps = 123\n")
        .unwrap();
    assert!(!c.wm.loss.amas);
    assert_eq!(c.train.steps, 123);
    assert_eq!(c.wm.rssm.deter, 64, "untouched keys keep the preset");
    let c = c
        .set("wm.loss.amas_rule=above")
        .unwrap()
        .set("behavior.gamma=0.99")
        .unwrap();
    assert_eq!(c.wm.loss.amas_rule, AmasRule::Above);
    assert_eq!(c.behavior.gamma, 0.99);
    let e = c.set("wm.loss.amsa=false").unwrap_err().to_string();
    assert!(e.contains("wm.loss.amsa"), "{e}");
    let e = c.set("wm.loss.focal_alpha=2.0").unwrap_err().to_string();
    assert!(e.contains("focal_alpha"), "{e}");
    let e = c.set("train.steps=many").unwrap_err().to_string();
    assert!(e.contains("train.steps"), "{e}");
    let e = c.merge_toml("[wm]\nfoo = 1\n").unwrap_err().to_string();
    assert!(e.contains("wm.foo"), "{e}");
    assert!(c.set("wm").is_err());
    // The paper preset's schedule is [T]'s.
    let p = Config::preset(Preset::Paper);
    assert_eq!(
        (
            p.train.batch_size,
            p.train.batch_length,
            p.train.prefill,
            p.train.pretrain
        ),
        (16, 64, 2500, 100)
    );
    assert_eq!(p.train.updates_per_step, 1.0);
    assert_eq!(p.behavior.horizon, 15);
}
