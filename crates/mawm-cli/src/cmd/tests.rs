use super::*;

#[test]
fn the_protocol_applies_to_paper_only_and_the_user_overrides_it() {
    let a = layer(Preset::Paper, Mode::Mawm, Some("atari:pong"), None, &[]).unwrap();
    assert_eq!(a.protocol, Some(Protocol::ATARI_100K));
    assert_eq!(a.cfg.train.final_evaluation_episodes(), 100);
    let d = layer(
        Preset::Paper,
        Mode::Mawm,
        Some("dmc:cheetah_run"),
        None,
        &[],
    )
    .unwrap();
    assert_eq!(d.cfg.train.steps, 500_000);
    assert!(protocol_line(&d, "dmc:cheetah_run").contains("DeepMind Control"));
    let o = layer(
        Preset::Paper,
        Mode::Mawm,
        Some("dmc:cheetah_run"),
        None,
        &["train.steps=1000".into()],
    )
    .unwrap();
    assert_eq!(o.cfg.train.steps, 1000);
    assert!(protocol_line(&o, "dmc:cheetah_run").contains("overridden: train.steps = 1000"));
    let t = layer(Preset::Tiny, Mode::Mawm, Some("atari:pong"), None, &[]).unwrap();
    assert_eq!(t.protocol, None);
    assert_eq!(t.cfg.train.steps, Config::preset(Preset::Tiny).train.steps);
    assert!(protocol_line(&t, "atari:pong").contains("none applied"));
    let dot = layer(Preset::Paper, Mode::Mawm, Some("dot"), None, &[]).unwrap();
    assert_eq!(dot.protocol, None);
}

#[test]
fn an_offline_run_json_with_one_held_out_path_reads_as_a_list() {
    let one: OfflineInfo = serde_json::from_str(
        r#"{"dataset": "d", "updates": 5, "eval_env": null, "eval_data": "data/h"}"#,
    )
    .unwrap();
    assert_eq!(one.eval_data, [PathBuf::from("data/h")]);
    let many: OfflineInfo = serde_json::from_str(
        r#"{"dataset": "d", "updates": 5, "eval_env": null, "eval_data": ["a", "b"]}"#,
    )
    .unwrap();
    assert_eq!(many.eval_data, [PathBuf::from("a"), PathBuf::from("b")]);
    let none: OfflineInfo =
        serde_json::from_str(r#"{"dataset": "d", "updates": 5, "eval_env": null}"#).unwrap();
    assert!(none.eval_data.is_empty());
}
