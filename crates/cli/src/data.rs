//! `avatargen data …`: parses flags and calls `avatargen::data`.

use anyhow::{bail, Result};
use avatargen::data::{
    check_dataset, synthesize, CameraChoice, CheckOptions, Lighting, OpenOptions, SynthOptions,
};
use avatargen::labelling::align::Background;
use avatargen::labelling::import::{import, ImportRequest, Tool};
use avatargen::labelling::label::{label_folder, LabelOptions, LabelRequest};
use avatargen_body::BodyPose;
use clap::Subcommand;
use std::path::PathBuf;

#[derive(Subcommand)]
pub enum DataCommand {
    /// Render a synthetic dataset of clothed people (images, labels, depth, masks, 2D joints).
    Synth {
        /// Output folder (created; refused if it already holds a dataset, see --overwrite).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 256)]
        count: usize,
        /// Image side in pixels.
        #[arg(long, default_value_t = 128)]
        resolution: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// `default` (the bundled body) or an SMPL-format .npz.
        #[arg(long, default_value = "default")]
        model: String,
        /// Constant background colour, sRGB `R,G,B`.
        #[arg(long, value_delimiter = ',', default_value = "236,236,236")]
        background: Vec<u8>,
        /// Fraction of people who may wear skirts, dresses and voluminous hair.
        #[arg(long, default_value_t = 0.5)]
        loose_fraction: f32,
        /// Replace a dataset already in --out.
        #[arg(long)]
        overwrite: bool,
        /// Every image in this body label (a JSON pose file, its betas included): with
        /// `--camera front`, a set at one fixed label, where only clothes differ.
        #[arg(long)]
        pose: Option<PathBuf>,
        /// `sampled` (a fashion-photo view per image) or `front` (one frontal view).
        #[arg(long, default_value = "sampled")]
        camera: CameraChoice,
        /// `lambert` (shaded under a light drawn per person) or `flat` (each garment its
        /// own colour, whatever the pose and view: what the generator's colour field in
        /// canonical space can represent exactly).
        #[arg(long, default_value = "lambert")]
        lighting: Lighting,
    },
    /// Label a folder of photos: find each person (BlazePose), fit body and camera, drop
    /// partial bodies and poor fits (listed in rejected.json), crop around the body with the
    /// background removed, and write images/, dataset.json and contact_sheet.png.
    Label {
        /// Folder of JPEG, PNG or WebP photos.
        photos: PathBuf,
        /// Dataset folder to write.
        #[arg(long)]
        out: PathBuf,
        /// `default` (the bundled body) or an SMPL-format .npz.
        #[arg(long, default_value = "default")]
        model: String,
        /// Side of the square output images.
        #[arg(long, default_value_t = 512)]
        resolution: usize,
        /// `white` (removed with the person mask) or `keep`.
        #[arg(long, default_value = "white")]
        background: Background,
        /// Field of view assumed across each photo's longer side, degrees.
        #[arg(long, default_value_t = 40.0)]
        fov: f64,
        /// Drop fits whose joints are off by more than this fraction of the person's size.
        #[arg(long, default_value_t = 0.05)]
        max_reprojection: f32,
        /// Photos fitted together.
        #[arg(long, default_value_t = 32)]
        batch: usize,
        /// Replace a dataset already in --out.
        #[arg(long)]
        overwrite: bool,
    },
    /// Validate a dataset folder or zip, print its distributions, write a contact sheet.
    Check {
        /// Dataset folder (holding dataset.json) or EG3D-style .zip.
        dir: PathBuf,
        /// Leave bad entries out and list them instead of failing.
        #[arg(long)]
        skip_bad: bool,
        /// Expected image side (default: the most common size).
        #[arg(long)]
        resolution: Option<usize>,
        /// Read image headers only instead of decoding every image.
        #[arg(long)]
        quick: bool,
        /// Contact sheet path (default: NAME.check.png beside the dataset).
        #[arg(long)]
        sheet: Option<PathBuf>,
        /// Images on the contact sheet (0: none).
        #[arg(long, default_value_t = 16)]
        samples: usize,
        /// Body model the labels are posed with.
        #[arg(long, default_value = "default")]
        model: String,
    },
    /// Turn the saved output of PARE, ROMP or 4D-Humans (PHALP tracking) into a dataset.
    Import {
        /// The estimator: pare, romp or 4d-humans.
        #[arg(long = "from", value_name = "TOOL")]
        tool: Tool,
        /// Its output: a .pkl / .npz file, or a folder of per-image files.
        file: PathBuf,
        /// The original images the estimator ran on.
        #[arg(long)]
        images: PathBuf,
        /// Dataset folder to write (images/, dataset.json, rejected.json).
        #[arg(long)]
        out: PathBuf,
        /// `default` (betas are dropped) or the SMPL-format .npz the estimator used.
        #[arg(long, default_value = "default")]
        model: String,
        /// Crop each photo around its body to this square size (as `data label` aligns,
        /// the intrinsics following), ready to train; without it the photos are linked as
        /// they are.
        #[arg(long)]
        resolution: Option<usize>,
    },
}

pub fn run(cmd: DataCommand) -> Result<()> {
    match cmd {
        DataCommand::Label {
            photos,
            out,
            model,
            resolution,
            background,
            fov,
            max_reprojection,
            batch,
            overwrite,
        } => {
            let summary = label_folder(&LabelRequest {
                photos,
                out: out.clone(),
                model: model.clone(),
                overwrite,
                options: LabelOptions {
                    resolution,
                    background,
                    fov_degrees: fov,
                    max_reprojection,
                    batch,
                    ..LabelOptions::default()
                },
                progress: true,
            })?;
            println!(
                "labelled {} of {} photos in {:.1} s ({:.2} photos/s); {} rejected (see {})",
                summary.labelled,
                summary.photos,
                summary.seconds,
                summary.photos_per_second,
                summary.rejected,
                out.join("rejected.json").display(),
            );
            if summary.labelled > 0 {
                println!(
                    "median joint error {:.1} px ({:.1}% of the person's size)",
                    summary.median_reprojection_px,
                    100.0 * summary.median_reprojection_relative
                );
            }
            if summary.labelled == 0 {
                bail!(
                    "no photo could be labelled (reasons in {})",
                    out.join("rejected.json").display()
                );
            }
            let report = check_dataset(
                &out,
                &CheckOptions {
                    model,
                    ..CheckOptions::default()
                },
            )?;
            print!("{report}");
            Ok(())
        }
        DataCommand::Synth {
            out,
            count,
            resolution,
            seed,
            model,
            background,
            loose_fraction,
            overwrite,
            pose,
            camera,
            lighting,
        } => {
            let [r, g, b] = background[..] else {
                bail!("--background takes three values R,G,B (0-255)");
            };
            let summary = synthesize(&SynthOptions {
                out,
                count,
                resolution,
                seed,
                model,
                background: [r, g, b],
                loose_fraction,
                overwrite,
                pose: pose.map(|p| BodyPose::from_json_file(&p)).transpose()?,
                camera,
                lighting,
                ..SynthOptions::default()
            })?;
            eprintln!(
                "wrote {} images ({} with loose garments or hair volume, {} fallback poses) to {} in {:.1} s",
                summary.images,
                summary.loose,
                summary.fallback_poses,
                summary.out.display(),
                summary.seconds
            );
            Ok(())
        }
        DataCommand::Check {
            dir,
            skip_bad,
            resolution,
            quick,
            sheet,
            samples,
            model,
        } => {
            let report = check_dataset(
                &dir,
                &CheckOptions {
                    open: OpenOptions {
                        skip_bad,
                        resolution,
                        verify_pixels: !quick,
                    },
                    sheet,
                    samples,
                    model,
                },
            )?;
            print!("{report}");
            Ok(())
        }
        DataCommand::Import {
            tool,
            file,
            images,
            out,
            model,
            resolution,
        } => {
            let summary = import(&ImportRequest {
                tool,
                from: file,
                images,
                out,
                model,
                resolution,
            })?;
            for r in &summary.rejected {
                eprintln!("skipped {}: {}", r.file, r.reason);
            }
            println!(
                "imported {} images from {tool} into {} ({} skipped, listed in rejected.json)",
                summary.imported,
                summary.out.display(),
                summary.rejected.len()
            );
            if summary.several_people > 0 {
                println!(
                    "{} images show several people; the largest was kept",
                    summary.several_people
                );
            }
            if summary.betas_dropped {
                println!(
                    "betas are SMPL's and were set to zero for the default body; pass \
                     --model SMPL.npz (the SMPL the estimator used) to keep them"
                );
            }
            let sizes: Vec<String> = summary
                .sizes
                .iter()
                .map(|((w, h), n)| format!("{w}x{h} ({n})"))
                .collect();
            if summary.sizes.len() > 1 || summary.sizes.keys().any(|(w, h)| w != h) {
                println!(
                    "image sizes: {}; training wants square images of one size: crop and \
                     resize them (the intrinsics change as docs/datasets.md says)",
                    sizes.join(", ")
                );
            }
            println!("next: avatargen data check {}", summary.out.display());
            Ok(())
        }
    }
}
