use super::*;
use crate::cmd::parse_flags;

fn plan(args: &[&str]) -> Result<InspectPlan> {
    resolve(&parse_flags::<InspectArgs>(args)?)
}

#[test]
fn the_outputs_are_resolved_without_writing() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log.mcap");
    std::fs::write(&log, b"").unwrap();
    let (l, csv, tb) = (
        log.to_str().unwrap(),
        tmp.path().join("m.csv"),
        tmp.path().join("tb"),
    );
    let p = plan(&[
        l,
        "--csv",
        csv.to_str().unwrap(),
        "--tensorboard",
        tb.to_str().unwrap(),
    ])
    .unwrap();
    assert_eq!(
        p,
        InspectPlan {
            file: log.clone(),
            csv: Some(CsvOut::File(csv.clone())),
            tensorboard: Some(tb.clone()),
            json: false,
        }
    );
    assert!(!csv.exists() && !tb.exists(), "resolving wrote a file");
    assert_eq!(plan(&[l, "--csv", "-"]).unwrap().csv, Some(CsvOut::Stdout));
}

#[test]
fn the_log_is_never_an_output() {
    let tmp = tempfile::tempdir().unwrap();
    let log = tmp.path().join("log.mcap");
    std::fs::write(&log, b"keep me").unwrap();
    let l = log.to_str().unwrap();
    let e = plan(&[l, "--csv", l]).unwrap_err();
    assert!(e.to_string().contains("is the log being read"), "{e}");
    let e = plan(&[l, "--tensorboard", l]).unwrap_err();
    assert!(e.to_string().contains("not a directory"), "{e}");
    let e = plan(&[tmp.path().join("absent.mcap").to_str().unwrap()]).unwrap_err();
    assert!(e.to_string().contains("is not a file"), "{e}");
    assert_eq!(std::fs::read(&log).unwrap(), b"keep me");
}
