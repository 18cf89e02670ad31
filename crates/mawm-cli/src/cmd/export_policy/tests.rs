use super::*;

#[test]
fn a_run_directory_means_its_checkpoints() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    std::fs::create_dir_all(run.join("checkpoint")).unwrap();
    let out = tmp.path().join("policy");
    let p = resolve(&run, &out).unwrap();
    assert_eq!(p.from, run.join("checkpoint"));
    assert_eq!(p.out, out);
    assert!(!out.exists(), "resolving wrote the output");
    let ck = run.join("checkpoint");
    assert_eq!(resolve(&ck, &out).unwrap().from, ck);
}

#[test]
fn nothing_is_overwritten_and_a_missing_run_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let e = resolve(tmp.path(), tmp.path()).unwrap_err();
    assert!(e.to_string().contains("already exists"), "{e}");
    let absent = tmp.path().join("absent");
    let e = resolve(&absent, &tmp.path().join("out")).unwrap_err();
    assert!(e.to_string().contains("is not a directory"), "{e}");
}
