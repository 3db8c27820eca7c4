//! Malformed variants of every input kind (config, checkpoint, body model, pose,
//! dataset folder and zip, image, motion), given to the built `avatargen` binary as a
//! user would: each must end with a non-zero exit, a message naming the file (and for
//! datasets the entry, for the others the field), and no panic (exit 101 or 134, or
//! "panicked" on stderr). The inputs are small and nothing trains, so the whole file
//! runs in seconds.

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

/// The most digits in a row an error may print: a u64 has 20, and a float past that
/// (`1e30` written out) is to be printed compactly.
const MAX_DIGITS: usize = 20;

/// The command failed cleanly: a non-zero exit that is not a panic or an abort, an
/// error that names every one of `names`, and no number in it written out with more
/// than [`MAX_DIGITS`] digits.
fn expect_clean_failure(case: &str, args: &[&str], names: &[&str]) {
    let out = avatargen(args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    let code = out.status.code();
    assert!(!out.status.success(), "{case}: accepted (stderr: {stderr})");
    assert!(
        !matches!(code, Some(101) | Some(134) | None) && !stderr.contains("panicked"),
        "{case}: crashed with {code:?}: {stderr}"
    );
    let longest = stderr
        .split(|c: char| !c.is_ascii_digit())
        .map(str::len)
        .max()
        .unwrap_or(0);
    assert!(
        longest <= MAX_DIGITS,
        "{case}: a number of {longest} digits: {stderr}"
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
            "label scale -1e30",
            Box::new(|d| edit_labels(d, |l| l[1][1][25] = json!(-1e30))),
            vec![ENTRY, "scale is -1e30"],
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

/// One file of a hand-written zip: stored (uncompressed) as EG3D's `dataset_tool.py`
/// writes them. `claimed_size` makes the central directory claim another uncompressed
/// size through a zip64 extra field, as a hostile or broken writer could.
struct ZipEntry {
    name: String,
    data: Vec<u8>,
    claimed_size: Option<u64>,
}

impl ZipEntry {
    fn new(name: &str, data: Vec<u8>) -> Self {
        ZipEntry {
            name: name.into(),
            data,
            claimed_size: None,
        }
    }
}

/// The bytes of a zip holding `entries`, written by hand so that its sizes can lie.
fn zip_bytes(entries: &[ZipEntry]) -> Vec<u8> {
    let u16le = |v: usize| (v as u16).to_le_bytes();
    let u32le = |v: u64| (v as u32).to_le_bytes();
    let mut out = Vec::new();
    let mut directory = Vec::new();
    for e in entries {
        let offset = out.len() as u64;
        let crc = crc32(&e.data);
        let size = e.data.len() as u64;
        out.extend_from_slice(&0x0403_4b50u32.to_le_bytes());
        out.extend_from_slice(&[20, 0, 0, 0, 0, 0, 0, 0, 0x21, 0]);
        out.extend_from_slice(&crc.to_le_bytes());
        out.extend_from_slice(&u32le(size));
        out.extend_from_slice(&u32le(size));
        out.extend_from_slice(&u16le(e.name.len()));
        out.extend_from_slice(&u16le(0));
        out.extend_from_slice(e.name.as_bytes());
        out.extend_from_slice(&e.data);

        let (listed, extra) = match e.claimed_size {
            // Both sizes marked as in the zip64 field, which then holds them in order.
            Some(claim) => {
                let mut extra = vec![1, 0, 16, 0];
                extra.extend_from_slice(&claim.to_le_bytes());
                extra.extend_from_slice(&claim.to_le_bytes());
                (0xffff_ffffu64, extra)
            }
            None => (size, Vec::new()),
        };
        directory.extend_from_slice(&0x0201_4b50u32.to_le_bytes());
        directory.extend_from_slice(&[45, 0, 45, 0, 0, 0, 0, 0, 0, 0, 0x21, 0]);
        directory.extend_from_slice(&crc.to_le_bytes());
        directory.extend_from_slice(&u32le(listed));
        directory.extend_from_slice(&u32le(listed));
        directory.extend_from_slice(&u16le(e.name.len()));
        directory.extend_from_slice(&u16le(extra.len()));
        // Comment length, disk, internal and external attributes.
        directory.extend_from_slice(&[0; 10]);
        directory.extend_from_slice(&u32le(offset));
        directory.extend_from_slice(e.name.as_bytes());
        directory.extend_from_slice(&extra);
    }
    let start = out.len() as u64;
    out.extend_from_slice(&directory);
    out.extend_from_slice(&0x0605_4b50u32.to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    out.extend_from_slice(&u16le(entries.len()));
    out.extend_from_slice(&u16le(entries.len()));
    out.extend_from_slice(&u32le(directory.len() as u64));
    out.extend_from_slice(&u32le(start));
    out.extend_from_slice(&u16le(0));
    out
}

/// The files of the valid folder dataset `dir`, by their names inside it.
fn dataset_files(dir: &Path) -> Vec<ZipEntry> {
    let mut names = vec!["dataset.json".to_string()];
    let mut images: Vec<String> = std::fs::read_dir(dir.join("img"))
        .unwrap()
        .map(|e| format!("img/{}", e.unwrap().file_name().to_string_lossy()))
        .collect();
    images.sort();
    names.extend(images);
    names
        .iter()
        .map(|n| ZipEntry::new(n, std::fs::read(dir.join(n)).unwrap()))
        .collect()
}

fn entry<'a>(files: &'a mut [ZipEntry], name: &str) -> &'a mut ZipEntry {
    files.iter_mut().find(|e| e.name == name).unwrap()
}

/// `dataset.json` of `files` edited by `edit`.
fn edit_zipped_labels(files: &mut [ZipEntry], edit: impl Fn(&mut Value)) {
    let labels = entry(files, "dataset.json");
    let mut root: Value = serde_json::from_slice(&labels.data).unwrap();
    edit(&mut root);
    labels.data = root.to_string().into_bytes();
}

#[test]
fn malformed_dataset_zips_fail_cleanly_naming_the_zip_and_entry() {
    let root = tempfile::tempdir().unwrap();
    let folder = root.path().join("folder");
    dataset(&folder, 3);
    let terabyte = 1u64 << 40;
    type Make = Box<dyn Fn(Vec<ZipEntry>) -> Vec<u8>>;
    let cases: Vec<(&str, Make, Vec<&str>)> = vec![
        (
            "an image entry claims a terabyte (zip64)",
            Box::new(move |mut f| {
                entry(&mut f, ENTRY).claimed_size = Some(terabyte);
                zip_bytes(&f)
            }),
            vec![ENTRY, "claims 1099511627776 bytes"],
        ),
        (
            "dataset.json claims a terabyte (zip64)",
            Box::new(move |mut f| {
                entry(&mut f, "dataset.json").claimed_size = Some(terabyte);
                zip_bytes(&f)
            }),
            vec!["dataset.json", "claims 1099511627776 bytes"],
        ),
        (
            "truncated",
            Box::new(|f| {
                let mut b = zip_bytes(&f);
                b.truncate(b.len() / 2);
                b
            }),
            vec!["readable zip"],
        ),
        (
            "not a zip",
            Box::new(|_| b"PK\x03\x04 and then nothing a zip holds".to_vec()),
            vec!["readable zip"],
        ),
        (
            "an image's bytes damaged (CRC mismatch)",
            Box::new(|f| {
                let mut b = zip_bytes(&f);
                // Local headers are 30 bytes and the name, then the data.
                let before: usize = f
                    .iter()
                    .take_while(|e| e.name != ENTRY)
                    .map(|e| 30 + e.name.len() + e.data.len())
                    .sum();
                let image = f.iter().find(|e| e.name == ENTRY).unwrap().data.len();
                b[before + 30 + ENTRY.len() + image / 2] ^= 0xff;
                b
            }),
            vec![ENTRY],
        ),
        (
            "an entry escaping the root",
            Box::new(|mut f| {
                edit_zipped_labels(&mut f, |r| r["labels"][1][0] = json!("../x.png"));
                f.push(ZipEntry::new("../x.png", f[2].data.clone()));
                zip_bytes(&f)
            }),
            vec!["../x.png", "not a relative path inside the dataset"],
        ),
        (
            "an absolute entry",
            Box::new(|mut f| {
                edit_zipped_labels(&mut f, |r| r["labels"][1][0] = json!("/img/1.png"));
                zip_bytes(&f)
            }),
            vec!["/img/1.png", "not a relative path inside the dataset"],
        ),
        (
            "no dataset.json",
            Box::new(|f| zip_bytes(&f[1..])),
            vec!["has no dataset.json"],
        ),
        (
            "empty zip",
            Box::new(|_| zip_bytes(&[])),
            vec!["has no dataset.json"],
        ),
        (
            "dataset.json in two folders",
            Box::new(|f| {
                let json = f[0].data.clone();
                zip_bytes(&[
                    ZipEntry::new("a/dataset.json", json.clone()),
                    ZipEntry::new("b/dataset.json", json),
                ])
            }),
            vec!["has no dataset.json"],
        ),
        (
            "dataset.json not UTF-8",
            Box::new(|mut f| {
                entry(&mut f, "dataset.json").data = vec![0xff, 0xfe, b'{', b'}'];
                zip_bytes(&f)
            }),
            vec!["dataset.json", "UTF-8"],
        ),
        (
            "labels an object",
            Box::new(|mut f| {
                edit_zipped_labels(&mut f, |r| r["labels"] = json!({"img/0.png": [1, 2]}));
                zip_bytes(&f)
            }),
            vec!["dataset.json", "\"labels\" must be a list"],
        ),
        (
            "an entry's name a number",
            Box::new(|mut f| {
                edit_zipped_labels(&mut f, |r| r["labels"][1][0] = json!(17));
                zip_bytes(&f)
            }),
            vec!["#1", "not a string"],
        ),
        (
            "an entry's label a string",
            Box::new(|mut f| {
                edit_zipped_labels(&mut f, |r| r["labels"][1][1] = json!("camera"));
                zip_bytes(&f)
            }),
            vec![ENTRY, "not a list of floats"],
        ),
        (
            "a label float a boolean",
            Box::new(|mut f| {
                edit_zipped_labels(&mut f, |r| r["labels"][1][1][3] = json!(true));
                zip_bytes(&f)
            }),
            vec![ENTRY, "float 3 is true"],
        ),
        (
            "an image that is not a PNG",
            Box::new(|mut f| {
                entry(&mut f, ENTRY).data = b"GIF89a\x10\x00\x10\x00".to_vec();
                zip_bytes(&f)
            }),
            vec![ENTRY, "neither a PNG nor a JPEG"],
        ),
        (
            "an image missing from the zip",
            Box::new(|f| {
                let kept: Vec<ZipEntry> = f.into_iter().filter(|e| e.name != ENTRY).collect();
                zip_bytes(&kept)
            }),
            vec![ENTRY, "missing"],
        ),
    ];
    for (i, (case, make, names)) in cases.into_iter().enumerate() {
        let zip = root.path().join(format!("set{i}.zip"));
        std::fs::write(&zip, make(dataset_files(&folder))).unwrap();
        let mut expected = vec![s(&zip)];
        expected.extend(names);
        expect_clean_failure(
            case,
            &["data", "check", s(&zip), "--samples", "0"],
            &expected,
        );
    }
    // The builder itself writes zips the reader takes: the same files, unbroken, pass.
    let good = root.path().join("good.zip");
    std::fs::write(&good, zip_bytes(&dataset_files(&folder))).unwrap();
    let out = avatargen(&["data", "check", s(&good), "--samples", "0"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A `.npy` (version 1.0) whose header declares `descr` and `shape` (a Python tuple,
/// which need not match `data`).
fn npy(descr: &str, shape: &str, data: &[u8]) -> Vec<u8> {
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

fn f8(values: &[f64]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// An AMASS-style `.npz`: `frames` frames of SMPL poses (72 values) at 30 fps, edited by
/// `edit` (arrays by name, as `.npy` bytes).
fn amass(frames: usize, edit: impl Fn(&mut Vec<(String, Vec<u8>)>)) -> Vec<u8> {
    let mut arrays = vec![
        (
            "poses".to_string(),
            npy(
                "<f8",
                &format!("({frames}, 72)"),
                &f8(&vec![0.05; frames * 72]),
            ),
        ),
        (
            "trans".to_string(),
            npy(
                "<f8",
                &format!("({frames}, 3)"),
                &f8(&vec![0.0; frames * 3]),
            ),
        ),
        (
            "mocap_framerate".to_string(),
            npy("<f8", "()", &f8(&[30.0])),
        ),
    ];
    edit(&mut arrays);
    let entries: Vec<ZipEntry> = arrays
        .into_iter()
        .map(|(name, bytes)| ZipEntry::new(&format!("{name}.npy"), bytes))
        .collect();
    zip_bytes(&entries)
}

fn set_array(arrays: &mut Vec<(String, Vec<u8>)>, name: &str, bytes: Vec<u8>) {
    arrays.retain(|(n, _)| n != name);
    arrays.push((name.to_string(), bytes));
}

#[test]
fn malformed_motion_files_fail_cleanly_naming_the_file_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("animation");
    let mut poses = [0.05; 72];
    poses[10] = 1e30;
    let npz_cases: Vec<(&str, Vec<u8>, Vec<&str>)> = vec![
        ("empty", Vec::new(), vec![]),
        ("garbage", b"PK\x03\x04 not a zip".to_vec(), vec![]),
        (
            "no poses",
            amass(2, |a| a.retain(|(n, _)| n != "poses")),
            vec!["poses", "missing"],
        ),
        (
            "no frame rate",
            amass(2, |a| a.retain(|(n, _)| n != "mocap_framerate")),
            vec!["mocap_framerate"],
        ),
        (
            "frame rate NaN",
            amass(2, |a| {
                set_array(a, "mocap_framerate", npy("<f8", "()", &f8(&[f64::NAN])))
            }),
            vec!["mocap_framerate"],
        ),
        (
            "two frame rates",
            amass(2, |a| {
                set_array(a, "mocap_framerate", npy("<f8", "(2,)", &f8(&[30.0, 60.0])))
            }),
            vec!["mocap_framerate", "one number"],
        ),
        (
            "poses one-dimensional",
            amass(1, |a| {
                set_array(a, "poses", npy("<f8", "(72,)", &f8(&[0.0; 72])))
            }),
            vec!["poses", "frames × values"],
        ),
        (
            "poses 70 wide",
            amass(1, |a| {
                set_array(a, "poses", npy("<f8", "(1, 70)", &f8(&[0.0; 70])))
            }),
            vec!["poses", "70 values per frame"],
        ),
        (
            "poses NaN",
            amass(1, |a| {
                set_array(a, "poses", npy("<f8", "(1, 72)", &f8(&[f64::NAN; 72])))
            }),
            vec!["poses", "frame 0"],
        ),
        (
            "a rotation of 1e30",
            amass(1, |a| {
                set_array(a, "poses", npy("<f8", "(1, 72)", &f8(&poses)))
            }),
            vec!["poses", "frame 0", "joint 3", "1e30 rad"],
        ),
        (
            "trans of the wrong shape",
            amass(2, |a| {
                set_array(a, "trans", npy("<f8", "(2, 2)", &f8(&[0.0; 4])))
            }),
            vec!["trans", "2 × 3"],
        ),
        (
            "trans of 1e30",
            amass(1, |a| {
                set_array(a, "trans", npy("<f8", "(1, 3)", &f8(&[1e30, 0.0, 0.0])))
            }),
            vec!["trans", "frame 0", "1e30 m"],
        ),
        ("no frames", amass(0, |_| {}), vec!["poses", "no frames"]),
        (
            "a million frames declared",
            amass(1, |a| {
                set_array(a, "poses", npy("<f8", "(1000000, 72)", &f8(&[0.0; 72])))
            }),
            vec!["poses", "1000000 frames, more than the 144000"],
        ),
        (
            "a billion frames declared",
            amass(1, |a| {
                set_array(a, "poses", npy("<f8", "(1000000000, 72)", &f8(&[0.0; 72])))
            }),
            vec!["poses", "declares shape [1000000000, 72]"],
        ),
        (
            "a shape whose size overflows",
            amass(1, |a| {
                set_array(
                    a,
                    "poses",
                    npy("<f8", "(4294967296, 4294967296, 72)", &f8(&[0.0; 72])),
                )
            }),
            vec!["poses", "declares shape"],
        ),
        (
            "a negative shape",
            amass(1, |a| {
                set_array(a, "poses", npy("<f8", "(-1, 72)", &f8(&[0.0; 72])))
            }),
            vec!["poses", "not a size"],
        ),
        (
            "a header claiming 4 GB",
            amass(1, |a| {
                let mut b = b"\x93NUMPY\x02\x00".to_vec();
                b.extend_from_slice(&u32::MAX.to_le_bytes());
                b.extend_from_slice(b"{'descr': '<f8'");
                set_array(a, "poses", b)
            }),
            vec!["poses", "header"],
        ),
        (
            "poses of strings",
            amass(1, |a| {
                set_array(a, "poses", npy("<U3", "(1, 72)", &[b'a'; 72 * 12]))
            }),
            vec!["poses", "dtype"],
        ),
        (
            "fewer values than the shape",
            amass(1, |a| {
                set_array(a, "poses", npy("<f8", "(3, 72)", &f8(&[0.0; 72])))
            }),
            vec!["poses"],
        ),
        (
            "root_orient and pose_body of different lengths",
            amass(1, |a| {
                a.retain(|(n, _)| n != "poses" && n != "trans");
                set_array(a, "root_orient", npy("<f8", "(2, 3)", &f8(&[0.0; 6])));
                set_array(a, "pose_body", npy("<f8", "(1, 63)", &f8(&[0.0; 63])));
            }),
            vec!["pose_body", "frame count"],
        ),
    ];
    let npz = dir.path().join("bad_motion.npz");
    for (case, bytes, names) in npz_cases {
        std::fs::write(&npz, bytes).unwrap();
        expect_motion_failure(case, &npz, &out, &names, &[]);
    }

    let frame = BodyPose::default().to_json();
    let with_frame = |key: &str, value: Value| {
        let mut f = frame.clone();
        f[key] = value;
        json!({"fps": 30, "frames": [frame.clone(), f]}).to_string()
    };
    let many = |n: usize| json!({"fps": 30, "frames": vec![json!({}); n]}).to_string();
    let json_cases: Vec<(&str, String, Vec<&str>)> = vec![
        ("empty", String::new(), vec!["not valid JSON"]),
        (
            "not JSON",
            "{\"fps\": 30, \"frames\": [".into(),
            vec!["not valid JSON"],
        ),
        ("a list", "[{}, {}]".into(), vec!["\"fps\""]),
        (
            "fps missing",
            json!({"frames": [{}]}).to_string(),
            vec!["fps"],
        ),
        (
            "fps a string",
            json!({"fps": "30", "frames": [{}]}).to_string(),
            vec!["fps", "not a number"],
        ),
        (
            "fps 0",
            json!({"fps": 0, "frames": [{}]}).to_string(),
            vec!["fps", "outside"],
        ),
        (
            "fps 1e300",
            json!({"fps": 1e300, "frames": [{}]}).to_string(),
            vec!["fps", "1e300 is outside"],
        ),
        (
            "frames missing",
            json!({"fps": 30}).to_string(),
            vec!["frames"],
        ),
        (
            "frames an object",
            json!({"fps": 30, "frames": {"0": {}}}).to_string(),
            vec!["frames", "not a list"],
        ),
        (
            "no frames",
            json!({"fps": 30, "frames": []}).to_string(),
            vec!["frames", "no frames"],
        ),
        (
            "a frame that is a number",
            json!({"fps": 30, "frames": [{}, 3]}).to_string(),
            vec!["frames[1]"],
        ),
        (
            "a frame with 68 body_pose values",
            with_frame("body_pose", json!(vec![0.0; 68])),
            vec!["frames[1].body_pose", "68"],
        ),
        (
            "a frame with a null rotation",
            with_frame("global_orient", json!([null, 0.0, 0.0])),
            vec!["frames[1].global_orient"],
        ),
        (
            "a frame with a bare NaN (as Python writes it)",
            r#"{"fps": 30, "frames": [{"transl": [NaN, 0, 0]}]}"#.into(),
            vec!["not valid JSON"],
        ),
        (
            "a frame with ragged rows",
            with_frame("body_pose", {
                let mut rows = vec![json!([0.0, 0.0]), json!([0.0, 0.0, 0.0, 0.0])];
                rows.extend((0..21).map(|_| json!([0.0, 0.0, 0.0])));
                Value::Array(rows)
            }),
            vec!["frames[1].body_pose", "ragged"],
        ),
        (
            "a frame with transl 1e30",
            with_frame("transl", json!([1e30, 0.0, 0.0])),
            vec!["frames[1].transl", "1e30 m"],
        ),
        (
            "a frame with an unknown field",
            with_frame("pose", json!([0.0])),
            vec!["frames[1].pose", "unknown field"],
        ),
        ("18001 frames", many(18_001), vec!["frames", "18001 frames"]),
    ];
    let motion = dir.path().join("bad_motion.json");
    for (case, text, names) in json_cases {
        std::fs::write(&motion, text).unwrap();
        expect_motion_failure(case, &motion, &out, &names, &[]);
    }
    // Three frames ten seconds apart are 20 s; at 1000 fps that is past the frame cap.
    std::fs::write(
        &motion,
        json!({"fps": 0.1, "frames": [{}, {}, {}]}).to_string(),
    )
    .unwrap();
    expect_motion_failure(
        "resampled past the frame cap",
        &motion,
        &out,
        &["20001 frames"],
        &["--fps", "1000"],
    );
    // A sparse file: its size is refused before a byte is read.
    let huge = std::fs::File::create(&motion).unwrap();
    huge.set_len(1 << 30).unwrap();
    drop(huge);
    expect_motion_failure("a 1 GiB file", &motion, &out, &["1073741824 bytes"], &[]);
    let bvh = dir.path().join("bad_motion.bvh");
    std::fs::write(&bvh, "HIERARCHY").unwrap();
    expect_motion_failure("a .bvh", &bvh, &out, &["unknown motion file type"], &[]);
    assert!(!out.exists(), "nothing is written for a bad motion");
}

/// `animate` with the motion file `motion` (and `extra` arguments) fails cleanly,
/// naming the file and `names`.
fn expect_motion_failure(case: &str, motion: &Path, out: &Path, names: &[&str], extra: &[&str]) {
    let mut args = vec![
        "animate",
        "--random-init",
        "--motion",
        s(motion),
        "--out",
        s(out),
    ];
    args.extend_from_slice(extra);
    let mut expected = vec![s(motion)];
    expected.extend_from_slice(names);
    expect_clean_failure(case, &args, &expected);
}
