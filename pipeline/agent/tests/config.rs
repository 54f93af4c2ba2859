//! Configuration: SB3's defaults, validation, and the serde contract.

use agent::SacConfig;

#[test]
fn defaults_are_stable_baselines3s() {
    let c = SacConfig::default();
    assert_eq!(c.hidden, vec![256, 256]);
    assert_eq!((c.batch_size, c.buffer_size, c.warmup_steps), (256, 1_000_000, 100));
    assert_eq!((c.updates_per_step, c.gamma, c.tau), (1.0, 0.99, 0.005));
    assert_eq!((c.actor_lr, c.critic_lr, c.alpha_lr), (3e-4, 3e-4, 3e-4));
    assert_eq!((c.init_alpha, c.target_entropy), (1.0, None));
    assert_eq!((c.log_std_min, c.log_std_max), (-20.0, 2.0));
    c.validate().unwrap();
}

#[test]
fn validation_rejects_bad_values() {
    let d = SacConfig::default;
    let bad = [
        ("batch 0", SacConfig { batch_size: 0, ..d() }),
        ("tau > 1", SacConfig { tau: 1.5, ..d() }),
        ("negative tau", SacConfig { tau: -0.1, ..d() }),
        ("negative actor lr", SacConfig { actor_lr: -1e-3, ..d() }),
        ("negative critic lr", SacConfig { critic_lr: -1e-3, ..d() }),
        ("negative alpha lr", SacConfig { alpha_lr: -1e-3, ..d() }),
        ("NaN lr", SacConfig { actor_lr: f64::NAN, ..d() }),
        ("empty hidden", SacConfig { hidden: vec![], ..d() }),
        ("zero width", SacConfig { hidden: vec![256, 0], ..d() }),
        ("buffer 0", SacConfig { buffer_size: 0, ..d() }),
        ("gamma > 1", SacConfig { gamma: 1.01, ..d() }),
        ("negative ratio", SacConfig { updates_per_step: -1.0, ..d() }),
        ("infinite ratio", SacConfig { updates_per_step: f64::INFINITY, ..d() }),
        ("alpha 0", SacConfig { init_alpha: 0.0, ..d() }),
        ("NaN entropy target", SacConfig { target_entropy: Some(f64::NAN), ..d() }),
        ("inverted log std bounds", SacConfig { log_std_min: 2.0, log_std_max: -20.0, ..d() }),
    ];
    for (what, c) in bad {
        let e = c.validate().expect_err(what);
        assert!(matches!(e, agent::AgentError::Config(_)), "{what}: {e}");
        println!("{what}: {e}");
    }
    SacConfig { tau: 1.0, updates_per_step: 0.4, target_entropy: Some(-3.0), ..d() }.validate().unwrap();
}

#[test]
fn serde_fills_defaults_and_rejects_unknown_keys() {
    let c: SacConfig = serde_json::from_str(r#"{"batch_size": 128, "updates_per_step": 0.4}"#).unwrap();
    assert_eq!(c, SacConfig { batch_size: 128, updates_per_step: 0.4, ..SacConfig::default() });
    assert!(serde_json::from_str::<SacConfig>(r#"{"batch": 128}"#).is_err());
    let back: SacConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
    assert_eq!(back, c);
}
