//! Malformed variants of every input kind, given to the built `avatargen` binary as a
//! user would: each must end with a non-zero exit, a message naming the file (and for
//! datasets the entry), and no panic (exit 101 or 134, or "panicked" on stderr). The
//! inputs are small and nothing trains, so the whole file runs in seconds.

use avatargen::config::Config;
use avatargen::data::labels::{write_dataset_json, Label};
use avatargen::io::images::{write_png, RgbImage};
use avatargen_body::testing::{random_model, write_model_npz};
use avatargen_body::BodyPose;
use avatargen_geometry::camera::Camera;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn avatargen(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_avatargen"))
        .args(args)
        .env("OMP_NUM_THREADS", "1")
        .env("RAYON_NUM_THREADS", "1")
        .output()
        .expect("the binary runs")
}

/// The command failed cleanly: a non-zero exit that is not a panic or an abort, and an
/// error that names every one of `names`.
fn expect_clean_failure(case: &str, args: &[&str], names: &[&str]) {
    let out = avatargen(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let code = out.status.code();
    assert!(!out.status.success(), "{case}: accepted (stderr: {stderr})");
    assert!(
        !matches!(code, Some(101) | Some(134) | None) && !stderr.contains("panicked"),
        "{case}: crashed with {code:?}: {stderr}"
    );
    for name in names {
        assert!(
            stderr.contains(name),
            "{case}: the error does not name {name:?}: {stderr}"
        );
    }
}

fn s(path: &Path) -> &str {
    path.to_str().unwrap()
}

#[test]
fn malformed_configs_fail_cleanly_naming_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let tiny = serde_json::to_value(Config::tiny()).unwrap();
    let edited = |section: &str, key: &str, value: Value| {
        let mut v = tiny.clone();
        v[section][key] = value;
        v.to_string()
    };
    let cases: Vec<(&str, String, &str)> = vec![
        ("empty", String::new(), "not a valid avatargen config"),
        (
            "not JSON",
            "{ this is not".into(),
            "not a valid avatargen config",
        ),
        ("a list", "[1, 2]".into(), "not a valid avatargen config"),
        (
            "channel_base 0",
            edited("generator", "channel_base", json!(0)),
            "generator.channel_base",
        ),
        (
            "mapping_layers 0",
            edited("generator", "mapping_layers", json!(0)),
            "generator.mapping_layers",
        ),
        (
            "decoder_hidden 0",
            edited("generator", "decoder_hidden", json!(0)),
            "generator.decoder_hidden",
        ),
        (
            "deformation_hidden 0",
            edited("generator", "deformation_hidden", json!(0)),
            "generator.deformation_hidden",
        ),
        (
            "superres_channels 0",
            edited("generator", "superres_channels", json!([0, 0])),
            "generator.superres_channels[0]",
        ),
        (
            "disc_channel_base 0",
            edited("train", "disc_channel_base", json!(0)),
            "train.disc_channel_base",
        ),
        (
            "triplane_resolution 2^20",
            edited("generator", "triplane_resolution", json!(1 << 20)),
            "generator.triplane_resolution",
        ),
        (
            "z_dim 1e9",
            edited("generator", "z_dim", json!(1_000_000_000)),
            "generator.z_dim",
        ),
        (
            "samples_per_ray 1e7",
            edited("generator", "samples_per_ray", json!(10_000_000)),
            "generator.samples_per_ray",
        ),
        (
            "negative size",
            edited("generator", "w_dim", json!(-4)),
            "not a valid avatargen config",
        ),
        (
            "fractional size",
            edited("generator", "w_dim", json!(1.5)),
            "not a valid avatargen config",
        ),
        (
            "huge number",
            edited("train", "lr_generator", json!(1e300)),
            "train.lr_generator",
        ),
        (
            "r1 interval absurd",
            edited("loss", "r1_interval", json!(u64::MAX)),
            "loss.r1_interval",
        ),
    ];
    for (case, text, field) in cases {
        let path = dir.path().join("bad_config.json");
        std::fs::write(&path, text).unwrap();
        expect_clean_failure(
            case,
            &[
                "generate",
                "--random-init",
                "--config",
                s(&path),
                "--seeds",
                "0",
                "--out",
                s(&out),
            ],
            &["bad_config.json", field],
        );
    }
    assert!(!out.exists(), "nothing is written for a bad config");
}

/// A safetensors file: `header` (JSON text) then `data`.
fn safetensors(path: &Path, header: &str, data: &[u8]) {
    let mut bytes = (header.len() as u64).to_le_bytes().to_vec();
    bytes.extend_from_slice(header.as_bytes());
    bytes.extend_from_slice(data);
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn malformed_checkpoints_fail_cleanly_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let path = dir.path().join("bad.safetensors");
    let config = |edit: fn(&mut Value)| {
        let mut c = serde_json::to_value(Config::tiny()).unwrap();
        edit(&mut c);
        json!({"__metadata__": {"format": "avatargen/1", "config": c.to_string()}}).to_string()
    };
    type Write = Box<dyn Fn(&Path)>;
    let cases: Vec<(&str, Write, &str)> = vec![
        (
            "empty",
            Box::new(|p| std::fs::write(p, b"").unwrap()),
            "too short",
        ),
        (
            "garbage",
            Box::new(|p| std::fs::write(p, b"\x01\x02\x03garbage bytes").unwrap()),
            "bad.safetensors",
        ),
        (
            "header past the end",
            Box::new(|p| {
                let mut b = u64::MAX.to_le_bytes().to_vec();
                b.extend_from_slice(b"{}");
                std::fs::write(p, b).unwrap()
            }),
            "runs past the end",
        ),
        (
            "header not JSON",
            Box::new(|p| safetensors(p, "{not json", &[])),
            "not valid JSON",
        ),
        (
            "overflowing shape",
            Box::new(|p| {
                safetensors(
                    p,
                    r#"{"t":{"dtype":"F32","shape":[4294967296,4294967296,16],"data_offsets":[0,16]}}"#,
                    &[0; 16],
                )
            }),
            "tensor `t`",
        ),
        (
            "shape whose size wraps to the data's",
            Box::new(|p| {
                safetensors(
                    p,
                    r#"{"t":{"dtype":"F32","shape":[4611686018427387905,4],"data_offsets":[0,16]}}"#,
                    &[0; 16],
                )
            }),
            "tensor `t`",
        ),
        (
            "negative shape",
            Box::new(|p| {
                safetensors(
                    p,
                    r#"{"t":{"dtype":"F32","shape":[-4],"data_offsets":[0,16]}}"#,
                    &[0; 16],
                )
            }),
            "tensor `t`",
        ),
        (
            "not avatargen",
            Box::new(|p| safetensors(p, r#"{"__metadata__":{"format":"other"}}"#, &[])),
            "not an avatargen checkpoint",
        ),
        (
            "config not JSON",
            Box::new(|p| {
                safetensors(
                    p,
                    r#"{"__metadata__":{"format":"avatargen/1","config":"{oops"}}"#,
                    &[],
                )
            }),
            "stored config",
        ),
        (
            "config with channel_base 0",
            Box::new(move |p| {
                safetensors(
                    p,
                    &config(|c| c["generator"]["channel_base"] = json!(0)),
                    &[],
                )
            }),
            "generator.channel_base",
        ),
        (
            "no tensors",
            Box::new(move |p| safetensors(p, &config(|_| {}), &[])),
            "does not match the model",
        ),
    ];
    for (case, write, expected) in cases {
        write(&path);
        expect_clean_failure(
            case,
            &[
                "generate",
                "--checkpoint",
                s(&path),
                "--seeds",
                "0",
                "--out",
                s(&out),
            ],
            &["bad.safetensors", expected],
        );
    }
}

#[test]
fn malformed_body_models_and_poses_fail_cleanly_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("body.obj");
    let model = dir.path().join("bad_model.npz");
    type Write = Box<dyn Fn(&Path)>;
    let npz_cases: Vec<(&str, Write)> = vec![
        ("empty", Box::new(|p| std::fs::write(p, b"").unwrap())),
        (
            "garbage",
            Box::new(|p| std::fs::write(p, b"PK\x03\x04 not really a zip").unwrap()),
        ),
        (
            "no v_template",
            Box::new(|p| {
                let mut m = random_model(1, 40, 4, false);
                m.omit.push("v_template".into());
                write_model_npz(p, &m).unwrap()
            }),
        ),
        (
            "weights of the wrong shape",
            Box::new(|p| {
                let mut m = random_model(1, 40, 4, false);
                m.overrides
                    .push(("weights".into(), vec![40, 7], vec![0.1; 280]));
                write_model_npz(p, &m).unwrap()
            }),
        ),
        (
            "NaN vertex",
            Box::new(|p| {
                let mut m = random_model(1, 40, 4, false);
                m.v_template[5] = f64::NAN;
                write_model_npz(p, &m).unwrap()
            }),
        ),
        (
            "face index out of range",
            Box::new(|p| {
                let mut m = random_model(1, 40, 4, false);
                m.faces[2] = 4000;
                write_model_npz(p, &m).unwrap()
            }),
        ),
    ];
    for (case, write) in npz_cases {
        write(&model);
        expect_clean_failure(
            case,
            &["body", "--model", s(&model), "--out", s(&out)],
            &["bad_model.npz"],
        );
    }

    let pose = dir.path().join("bad_pose.json");
    let good = BodyPose::default().to_json();
    let edited = |key: &str, value: Value| {
        let mut v = good.clone();
        v[key] = value;
        v.to_string()
    };
    let pose_cases: Vec<(&str, String)> = vec![
        ("empty", String::new()),
        ("not JSON", "{pose".into()),
        ("a number", "3".into()),
        ("short body_pose", edited("body_pose", json!(vec![0.0; 68]))),
        (
            "body_pose of strings",
            edited("body_pose", json!(vec!["a"; 69])),
        ),
        (
            "ragged nested body_pose (69 values in rows of 2, 4, 3, ...)",
            edited("body_pose", {
                let mut rows = vec![json!([0.0, 0.0]), json!([0.0, 0.0, 0.0, 0.0])];
                rows.extend((0..21).map(|_| json!([0.0, 0.0, 0.0])));
                Value::Array(rows)
            }),
        ),
        ("huge transl", edited("transl", json!([1e30, 0.0, 0.0]))),
        ("negative scale", edited("scale", json!(-1.0))),
        (
            "huge rotation",
            edited("global_orient", json!([1e6, 0.0, 0.0])),
        ),
        ("huge betas", edited("betas", json!([1e9]))),
    ];
    for (case, text) in pose_cases {
        std::fs::write(&pose, text).unwrap();
        expect_clean_failure(
            case,
            &["body", "--pose", s(&pose), "--out", s(&out)],
            &["bad_pose.json"],
        );
    }
    assert!(!out.exists(), "nothing is written for a bad input");
}

/// A valid dataset of `count` 16x16 images in `dir`.
fn dataset(dir: &Path, count: usize) -> Vec<(String, Label)> {
    std::fs::create_dir_all(dir.join("img")).unwrap();
    let labels: Vec<(String, Label)> = (0..count)
        .map(|i| {
            let camera = Camera::orbit(i as f32, 0.05, 4.0, [0.0; 3], 20.0).unwrap();
            (
                format!("img/{i}.png"),
                Label::new(&camera, BodyPose::default()),
            )
        })
        .collect();
    for (name, _) in &labels {
        write_png(&dir.join(name), &RgbImage::filled(16, 16, [40, 90, 200])).unwrap();
    }
    write_dataset_json(&dir.join("dataset.json"), &labels).unwrap();
    labels
}

fn edit_labels(dir: &Path, edit: impl Fn(&mut Vec<Value>)) {
    let path = dir.join("dataset.json");
    let mut root: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(root["labels"].as_array_mut().unwrap());
    std::fs::write(&path, root.to_string()).unwrap();
}

/// The entry the dataset cases damage.
const ENTRY: &str = "img/1.png";

#[test]
fn malformed_datasets_and_images_fail_cleanly_naming_the_entry() {
    let root = tempfile::tempdir().unwrap();
    type Break = Box<dyn Fn(&Path)>;
    let cases: Vec<(&str, Break, Vec<&str>)> = vec![
        (
            "no dataset.json",
            Box::new(|d| std::fs::remove_file(d.join("dataset.json")).unwrap()),
            vec!["has no dataset.json"],
        ),
        (
            "dataset.json not JSON",
            Box::new(|d| std::fs::write(d.join("dataset.json"), "{labels").unwrap()),
            vec!["dataset.json"],
        ),
        (
            "label too short",
            Box::new(|d| {
                edit_labels(d, |l| {
                    l[1][1].as_array_mut().unwrap().pop();
                })
            }),
            vec![ENTRY, "110 floats"],
        ),
        (
            "label huge transl",
            Box::new(|d| edit_labels(d, |l| l[1][1][26] = json!(1e30))),
            vec![ENTRY, "transl"],
        ),
        (
            "label huge rotation",
            Box::new(|d| edit_labels(d, |l| l[1][1][40] = json!(1e6))),
            vec![ENTRY, "body_pose"],
        ),
        (
            "camera far away",
            Box::new(|d| edit_labels(d, |l| l[1][1][3] = json!(1e20))),
            vec![ENTRY, "camera position x"],
        ),
        (
            "name outside",
            Box::new(|d| edit_labels(d, |l| l[1][0] = json!("../x.png"))),
            vec!["../x.png"],
        ),
        (
            "respelled duplicate",
            Box::new(|d| {
                edit_labels(d, |l| {
                    let mut again = l[1].clone();
                    again[0] = json!("./img//1.png");
                    l.push(again);
                })
            }),
            vec!["./img//1.png", "more than once"],
        ),
        (
            "image garbage",
            Box::new(|d| std::fs::write(d.join(ENTRY), b"\x89PNG\r\n\x1a\nnope").unwrap()),
            vec![ENTRY],
        ),
        (
            "image empty",
            Box::new(|d| std::fs::write(d.join(ENTRY), b"").unwrap()),
            vec![ENTRY, "empty"],
        ),
        (
            "image 1x1",
            Box::new(|d| write_png(&d.join(ENTRY), &RgbImage::filled(1, 1, [0, 0, 0])).unwrap()),
            vec![ENTRY, "1x1"],
        ),
        (
            "image header claims 20000x20000",
            Box::new(|d| {
                // A PNG signature and an IHDR chunk claiming 20000x20000 RGB, then nothing.
                let mut b = b"\x89PNG\r\n\x1a\n".to_vec();
                let mut ihdr = b"IHDR".to_vec();
                ihdr.extend_from_slice(&20000u32.to_be_bytes());
                ihdr.extend_from_slice(&20000u32.to_be_bytes());
                ihdr.extend_from_slice(&[8, 2, 0, 0, 0]);
                b.extend_from_slice(&13u32.to_be_bytes());
                b.extend_from_slice(&ihdr);
                b.extend_from_slice(&crc32(&ihdr).to_be_bytes());
                std::fs::write(d.join(ENTRY), b).unwrap()
            }),
            vec![ENTRY, "20000x20000"],
        ),
        (
            "image missing",
            Box::new(|d| std::fs::remove_file(d.join(ENTRY)).unwrap()),
            vec![ENTRY, "missing"],
        ),
    ];
    for (i, (case, damage, names)) in cases.into_iter().enumerate() {
        let d = root.path().join(format!("set{i}"));
        dataset(&d, 3);
        damage(&d);
        let mut expected = vec![s(&d)];
        expected.extend(names);
        expect_clean_failure(case, &["data", "check", s(&d), "--samples", "0"], &expected);
    }
}

/// CRC-32 (PNG's) of `bytes`.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xffff_ffffu32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 == 1 {
                (crc >> 1) ^ 0xedb8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

#[test]
fn the_suggestion_for_bad_entries_is_a_command_that_works() {
    let root = tempfile::tempdir().unwrap();
    let data: PathBuf = root.path().join("data");
    dataset(&data, 3);
    edit_labels(&data, |l| l[1][1][26] = json!(1e30));
    let run = root.path().join("run");
    let out = avatargen(&[
        "train",
        "--data",
        s(&data),
        "--out",
        s(&run),
        "--kimg",
        "0.001",
    ]);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{stderr}");
    // The hint is a whole command between backticks; run it as printed.
    let hint = stderr
        .split('`')
        .find(|part| part.starts_with("avatargen ") && part.contains("--skip-bad"))
        .unwrap_or_else(|| panic!("no runnable suggestion in: {stderr}"));
    let args: Vec<&str> = hint.split_whitespace().skip(1).collect();
    let followed = avatargen(&args);
    let stdout = String::from_utf8_lossy(&followed.stdout);
    assert!(
        followed.status.success(),
        "`{hint}` failed: {}",
        String::from_utf8_lossy(&followed.stderr)
    );
    assert!(
        stdout.contains("img/1.png") && stdout.contains("transl"),
        "{stdout}"
    );
}
