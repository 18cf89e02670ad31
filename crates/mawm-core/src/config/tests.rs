use super::*;
use crate::world_model::cbam::GateInit;
use crate::world_model::losses::AmasRule;

#[test]
fn paper_defaults_are_table_8() {
    let c = Preset::Paper.world_model();
    assert_eq!(c, WorldModelConfig::default());
    assert_eq!((c.image_size, c.image_channels), (64, 3));
    assert_eq!(
        (c.rssm.z_num, c.rssm.z_class, c.rssm.stoch_dim()),
        (64, 32, 2048)
    );
    assert_eq!(
        (c.rssm.deter, c.rssm.hidden, c.heads.units),
        (512, 512, 512)
    );
    assert!(c.motion_predictor && c.loss.harmonizers && !c.loss.first_frame_prediction);
    assert_eq!(c.loss.r_dizzy, 0.05);
    let s = c.loss.scales;
    assert_eq!(
        (s.video, s.motion, s.reward, s.cont, s.dyn_, s.rep),
        (1.0, 0.5, 1.0, 1.0, 0.5, 0.1)
    );
    assert_eq!(
        (c.loss.focal_alpha, c.loss.focal_gamma, c.loss.motion_weight),
        (0.15, 4.0, 0.5)
    );
    let o = c.optim;
    assert_eq!(
        (o.lr, o.eps, o.beta1, o.beta2, o.clip),
        (1e-4, 1e-8, 0.9, 0.999, Some(1000.0))
    );
    assert_eq!(c.encoder.embed_dim(64), 4096);
    assert_eq!(c.rssm.feat_dim(), 2560);
    for p in Preset::ALL {
        p.world_model().validate().unwrap();
        assert_eq!(p.to_string().parse::<Preset>().unwrap(), p);
    }
}

#[test]
fn presets_only_change_sizes() {
    let (paper, tiny) = (Preset::Paper.world_model(), Preset::Tiny.world_model());
    assert_eq!(paper.loss, tiny.loss);
    assert_eq!(paper.optim, tiny.optim);
    assert_eq!(paper.motion_predictor, tiny.motion_predictor);
    assert_ne!(paper.rssm, tiny.rssm);
}

#[test]
fn tiny_recipe_changes_only_the_named_optimiser_video_and_gate_keys() {
    let (paper, tiny) = (Config::preset(Preset::Paper), Config::preset(Preset::Tiny));
    let (p, t) = (paper.wm.optim, tiny.wm.optim);
    assert_eq!((t.lr, t.beta2), (1e-3, 0.9));
    assert_eq!(
        (t.beta1, t.eps, t.weight_decay, t.clip),
        (p.beta1, p.eps, p.weight_decay, p.clip)
    );
    assert_eq!(tiny.wm.loss.scales.video, 0.05);
    let mut loss = tiny.wm.loss;
    loss.scales.video = paper.wm.loss.scales.video;
    assert_eq!(loss, paper.wm.loss, "only the video weight differs");
    assert_eq!(tiny.behavior.actor_optim.lr, 3e-4);
    assert_eq!(tiny.behavior.critic_optim.lr, 3e-4);
    assert_eq!(
        tiny.behavior.actor_optim.beta2,
        paper.behavior.actor_optim.beta2
    );
    // The CPU recipe's encoder change: only the CBAM spatial gates' initial weights.
    assert_eq!(tiny.wm.encoder.cbam_spatial_init, GateInit::Zeros);
    assert_eq!(paper.wm.encoder.cbam_spatial_init, GateInit::TruncNormal);
    let mut enc = tiny.wm.encoder;
    enc.cbam_spatial_init = paper.wm.encoder.cbam_spatial_init;
    assert_eq!(enc.cbam, paper.wm.encoder.cbam);
    assert_eq!(
        (enc.cbam_lr_scale, enc.cbam_in_kernel, enc.cbam_out_kernel),
        (1.0, 3, 1)
    );
    // `small` keeps Table 8's optimiser, loss and initialisation.
    let small = Config::preset(Preset::Small);
    assert_eq!(small.wm.encoder.cbam_spatial_init, GateInit::TruncNormal);
    assert_eq!(
        (small.wm.optim, small.wm.loss),
        (paper.wm.optim, paper.wm.loss)
    );
    assert_eq!(small.behavior.actor_optim, paper.behavior.actor_optim);
}

#[test]
fn unknown_keys_and_bad_values_name_the_key() {
    let err = serde_json::from_str::<WorldModelConfig>(r#"{"rssm": {"z_nmu": 3}}"#)
        .unwrap_err()
        .to_string();
    assert!(err.contains("z_nmu"), "{err}");
    let mut c = WorldModelConfig::default();
    c.loss.focal_alpha = 1.5;
    assert!(c
        .validate()
        .unwrap_err()
        .to_string()
        .contains("loss.focal_alpha"));
    c = WorldModelConfig::default();
    c.encoder.cbam_out_reduction = 3;
    assert!(c
        .validate()
        .unwrap_err()
        .to_string()
        .contains("cbam_out_reduction"));
    assert!("huge".parse::<Preset>().is_err());
    // A partial override keeps the other defaults.
    let c: WorldModelConfig =
        serde_json::from_str(r#"{"loss": {"amas": false, "amas_rule": "above"}}"#).unwrap();
    assert!(!c.loss.amas && c.loss.amas_rule == AmasRule::Above && c.loss.focal_alpha == 0.15);
}
