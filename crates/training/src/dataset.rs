//! Reader of the generated dataset directory (the WidowX sim writes it).
//!
//! `DIR/manifest.json` (`schema_version` 1, `generator`, `seed`, `n`, `width`,
//! `height`, `camera`) and `DIR/samples.jsonl`, one sample per line with the
//! fields of [`SampleRecord`]; image paths are relative to `DIR`. Every
//! coordinate is normalized (x right, y down, in [0,1]); a value outside that
//! range, a wrong trace length, an image of another size than the manifest's
//! or a mask that is not 8-bit grey is an error naming the file and line.

use std::path::{Path, PathBuf};

use image::RgbImage;
use serde::{Deserialize, Serialize};

use pvla_contracts::TextOutput;

use crate::error::{Result, TrainingError};
use pvla_grounding::metrics::Mask;
use pvla_grounding::model::QueryTarget;

/// `manifest.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Must be 1.
    pub schema_version: u32,
    /// Who wrote the data set.
    pub generator: String,
    /// The generator's seed.
    pub seed: u64,
    /// Number of samples.
    pub n: usize,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// The camera model (kept as JSON: grounding works in image space).
    pub camera: serde_json::Value,
}

/// A distractor object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Distractor {
    /// Its description.
    pub description: String,
    /// Its normalized box.
    pub bbox: [f32; 4],
}

/// One line of `samples.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SampleRecord {
    /// Sample id.
    pub id: u32,
    /// Task key.
    pub task: String,
    /// The task instruction.
    pub instruction: String,
    /// Source object description.
    pub source: String,
    /// Goal description.
    pub goal: String,
    /// RGB image path.
    pub rgb: String,
    /// Depth image path (16-bit millimetres; not read by grounding).
    pub depth: String,
    /// Source object mask.
    pub source_mask: String,
    /// Functional part mask.
    pub part_mask: String,
    /// Goal region mask.
    pub goal_mask: String,
    /// PICK contact on the functional part.
    pub pick_point: [f32; 2],
    /// Source box.
    pub source_bbox: [f32; 4],
    /// Functional part box.
    pub part_bbox: [f32; 4],
    /// Goal box.
    pub goal_bbox: [f32; 4],
    /// PLACE target.
    pub place_point: [f32; 2],
    /// 8 waypoints of the source along a successful episode.
    pub trace: Vec<[f32; 2]>,
    /// Distractor objects.
    #[serde(default)]
    pub distractors: Vec<Distractor>,
}

/// A sample with its images decoded.
#[derive(Debug, Clone)]
pub struct Sample {
    /// The record.
    pub record: SampleRecord,
    /// The RGB image.
    pub image: RgbImage,
    /// Source mask.
    pub source_mask: Mask,
    /// Part mask.
    pub part_mask: Mask,
    /// Goal mask.
    pub goal_mask: Mask,
}

/// A loaded data set.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Where it was read from.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// Its samples, in file order.
    pub samples: Vec<Sample>,
}

fn format_err(path: &Path, message: String) -> TrainingError {
    TrainingError::Format {
        path: path.to_path_buf(),
        message,
    }
}

fn check_unit(path: &Path, line: usize, field: &str, values: &[f32]) -> Result<()> {
    if let Some(v) = values.iter().find(|v| !(0.0..=1.0).contains(*v)) {
        return Err(format_err(
            path,
            format!("line {line}: `{field}` value {v} is outside [0, 1]"),
        ));
    }
    Ok(())
}

fn check_box(path: &Path, line: usize, field: &str, b: &[f32; 4]) -> Result<()> {
    check_unit(path, line, field, b)?;
    if b[0] > b[2] || b[1] > b[3] {
        return Err(format_err(
            path,
            format!("line {line}: `{field}` {b:?} has min > max"),
        ));
    }
    Ok(())
}

impl SampleRecord {
    fn validate(&self, path: &Path, line: usize, waypoints: usize) -> Result<()> {
        check_unit(path, line, "pick_point", &self.pick_point)?;
        check_unit(path, line, "place_point", &self.place_point)?;
        check_box(path, line, "source_bbox", &self.source_bbox)?;
        check_box(path, line, "part_bbox", &self.part_bbox)?;
        check_box(path, line, "goal_bbox", &self.goal_bbox)?;
        if self.trace.len() != waypoints {
            return Err(format_err(
                path,
                format!(
                    "line {line}: `trace` has {} waypoints, expected {waypoints}",
                    self.trace.len()
                ),
            ));
        }
        for p in &self.trace {
            check_unit(path, line, "trace", p)?;
        }
        for d in &self.distractors {
            check_box(path, line, "distractors.bbox", &d.bbox)?;
        }
        Ok(())
    }
}

fn load_rgb(path: &Path, want: (u32, u32)) -> Result<RgbImage> {
    let img = image::open(path).map_err(|e| TrainingError::Image {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let img = match img {
        image::DynamicImage::ImageRgb8(i) => i,
        other => {
            return Err(TrainingError::Image {
                path: path.to_path_buf(),
                message: format!("expected 8-bit RGB, found {:?}", other.color()),
            });
        }
    };
    if img.dimensions() != want {
        return Err(TrainingError::Image {
            path: path.to_path_buf(),
            message: format!(
                "image is {}x{}, the manifest says {}x{}",
                img.width(),
                img.height(),
                want.0,
                want.1
            ),
        });
    }
    Ok(img)
}

fn load_mask(path: &Path, want: (u32, u32)) -> Result<Mask> {
    let img = image::open(path).map_err(|e| TrainingError::Image {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    let image::DynamicImage::ImageLuma8(g) = img else {
        return Err(TrainingError::Image {
            path: path.to_path_buf(),
            message: format!("expected an 8-bit grey mask, found {:?}", img.color()),
        });
    };
    if g.dimensions() != want {
        return Err(TrainingError::Image {
            path: path.to_path_buf(),
            message: format!(
                "mask is {}x{}, the manifest says {}x{}",
                g.width(),
                g.height(),
                want.0,
                want.1
            ),
        });
    }
    Ok(Mask {
        width: g.width() as usize,
        height: g.height() as usize,
        data: g.into_raw(),
    })
}

impl Dataset {
    /// Reads a data set; `limit` keeps only the first samples; traces must have `waypoints` points.
    pub fn load(dir: &Path, limit: Option<usize>, waypoints: usize) -> Result<Self> {
        let mpath = dir.join("manifest.json");
        let text = std::fs::read_to_string(&mpath).map_err(|e| TrainingError::io(&mpath, e))?;
        let manifest: Manifest =
            serde_json::from_str(&text).map_err(|e| format_err(&mpath, e.to_string()))?;
        if manifest.schema_version != 1 {
            return Err(format_err(
                &mpath,
                format!(
                    "schema_version {} is not supported (expected 1)",
                    manifest.schema_version
                ),
            ));
        }
        let spath = dir.join("samples.jsonl");
        let text = std::fs::read_to_string(&spath).map_err(|e| TrainingError::io(&spath, e))?;
        let size = (manifest.width, manifest.height);
        let mut samples = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            if limit.is_some_and(|l| samples.len() >= l) {
                break;
            }
            let record: SampleRecord = serde_json::from_str(line)
                .map_err(|e| format_err(&spath, format!("line {}: {e}", i + 1)))?;
            record.validate(&spath, i + 1, waypoints)?;
            samples.push(Sample {
                image: load_rgb(&dir.join(&record.rgb), size)?,
                source_mask: load_mask(&dir.join(&record.source_mask), size)?,
                part_mask: load_mask(&dir.join(&record.part_mask), size)?,
                goal_mask: load_mask(&dir.join(&record.goal_mask), size)?,
                record,
            });
        }
        if samples.is_empty() {
            return Err(format_err(&spath, "the data set has no samples".into()));
        }
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            samples,
        })
    }

    /// All instruction, description and template text, for building the tokenizer.
    pub fn corpus(&self) -> Result<Vec<String>> {
        let mut out = Vec::new();
        for s in &self.samples {
            let r = &s.record;
            for target in [QueryTarget::Pick, QueryTarget::Place, QueryTarget::Trace] {
                let q = target.query(&r.instruction, &r.source, &r.goal)?;
                out.push(pvla_grounding::text_baseline::slot_prompt(
                    &q,
                    TextOutput::Point,
                ));
                out.push(q);
            }
            for d in &r.distractors {
                out.push(d.description.clone());
            }
        }
        Ok(out)
    }
}

/// Writes a small synthetic data set in the generator's format (tests, benches, docs):
/// a grey table, a red source box with a darker functional part, a green goal box,
/// and a blue distractor, at positions drawn from `seed`.
pub fn write_synthetic(dir: &Path, n: usize, width: u32, height: u32, seed: u64) -> Result<()> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for sub in ["rgb", "depth", "masks"] {
        std::fs::create_dir_all(dir.join(sub)).map_err(|e| TrainingError::io(dir.join(sub), e))?;
    }
    let manifest = serde_json::json!({
        "schema_version": 1, "generator": "pvla-grounding synthetic", "seed": seed, "n": n,
        "width": width, "height": height, "camera": {}
    });
    let mpath = dir.join("manifest.json");
    std::fs::write(&mpath, manifest.to_string()).map_err(|e| TrainingError::io(&mpath, e))?;
    let (w, h) = (width as f32, height as f32);
    let mut lines = String::new();
    let to_box = |x0: f32, y0: f32, bw: f32, bh: f32| [x0, y0, x0 + bw, y0 + bh];
    let px = |b: [f32; 4]| {
        (
            (b[0] * (w - 1.0)).round() as u32,
            (b[1] * (h - 1.0)).round() as u32,
            (b[2] * (w - 1.0)).round() as u32,
            (b[3] * (h - 1.0)).round() as u32,
        )
    };
    let inside = |b: [f32; 4], u: u32, v: u32| {
        let (x0, y0, x1, y1) = px(b);
        u >= x0 && u <= x1 && v >= y0 && v <= y1
    };
    for id in 0..n {
        // Source in the left half, goal in the right half, distractor in the lower band.
        let src = to_box(
            rng.random_range(0.05..0.3),
            rng.random_range(0.05..0.45),
            0.16,
            0.22,
        );
        let part = [src[0], src[1], src[0] + 0.08, src[3]];
        let goal = to_box(
            rng.random_range(0.55..0.8),
            rng.random_range(0.05..0.55),
            0.16,
            0.22,
        );
        let dis = to_box(rng.random_range(0.05..0.8), 0.75, 0.14, 0.2);
        let mut rgb = RgbImage::from_pixel(width, height, image::Rgb([120, 120, 120]));
        let mut masks = [
            image::GrayImage::new(width, height),
            image::GrayImage::new(width, height),
            image::GrayImage::new(width, height),
        ];
        for v in 0..height {
            for u in 0..width {
                if inside(dis, u, v) {
                    rgb.put_pixel(u, v, image::Rgb([40, 60, 220]));
                }
                if inside(goal, u, v) {
                    rgb.put_pixel(u, v, image::Rgb([40, 200, 60]));
                    masks[2].put_pixel(u, v, image::Luma([255]));
                }
                if inside(src, u, v) {
                    rgb.put_pixel(u, v, image::Rgb([220, 40, 40]));
                    masks[0].put_pixel(u, v, image::Luma([255]));
                }
                if inside(part, u, v) {
                    rgb.put_pixel(u, v, image::Rgb([140, 20, 20]));
                    masks[1].put_pixel(u, v, image::Luma([255]));
                }
            }
        }
        let centre = |b: [f32; 4]| [(b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0];
        let (pick, place) = (centre(part), centre(goal));
        let start = centre(src);
        let trace: Vec<[f32; 2]> = (0..8)
            .map(|t| {
                let f = t as f32 / 7.0;
                let lift = 0.15 * (std::f32::consts::PI * f).sin();
                [
                    start[0] + f * (place[0] - start[0]),
                    (start[1] + f * (place[1] - start[1]) - lift).max(0.0),
                ]
            })
            .collect();
        let name = format!("{id:06}");
        let save = |img: &image::DynamicImage, rel: &str| -> Result<()> {
            let p = dir.join(rel);
            img.save(&p).map_err(|e| TrainingError::Image {
                path: p.clone(),
                message: e.to_string(),
            })
        };
        save(
            &image::DynamicImage::ImageRgb8(rgb),
            &format!("rgb/{name}.png"),
        )?;
        save(
            &image::DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(
                width,
                height,
                image::Luma([800u16]),
            )),
            &format!("depth/{name}.png"),
        )?;
        for (m, kind) in masks.iter().zip(["source", "part", "goal"]) {
            save(
                &image::DynamicImage::ImageLuma8(m.clone()),
                &format!("masks/{name}_{kind}.png"),
            )?;
        }
        let rec = SampleRecord {
            id: id as u32,
            task: "carrot_on_plate".into(),
            instruction: "put carrot on plate".into(),
            source: "the red carrot".into(),
            goal: "the green plate".into(),
            rgb: format!("rgb/{name}.png"),
            depth: format!("depth/{name}.png"),
            source_mask: format!("masks/{name}_source.png"),
            part_mask: format!("masks/{name}_part.png"),
            goal_mask: format!("masks/{name}_goal.png"),
            pick_point: pick,
            source_bbox: src,
            part_bbox: part,
            goal_bbox: goal,
            place_point: place,
            trace,
            distractors: vec![Distractor {
                description: "the blue cup".into(),
                bbox: dis,
            }],
        };
        lines.push_str(&serde_json::to_string(&rec).map_err(|e| format_err(dir, e.to_string()))?);
        lines.push('\n');
    }
    let spath = dir.join("samples.jsonl");
    std::fs::write(&spath, lines).map_err(|e| TrainingError::io(&spath, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn synthetic_data_round_trips_and_bad_lines_are_named() {
        let dir = tempfile::tempdir().unwrap();
        write_synthetic(dir.path(), 3, 32, 24, 1).unwrap();
        let ds = Dataset::load(dir.path(), None, 8).unwrap();
        assert_eq!(ds.samples.len(), 3);
        let s = &ds.samples[0];
        assert!(pvla_grounding::metrics::point_in_mask(
            s.record.place_point,
            &s.goal_mask
        ));
        assert!(pvla_grounding::metrics::point_in_mask(
            s.record.pick_point,
            &s.part_mask
        ));
        // Corrupt line 2: a point outside [0, 1].
        let p = dir.path().join("samples.jsonl");
        let text = std::fs::read_to_string(&p).unwrap();
        let mut lines: Vec<String> = text.lines().map(String::from).collect();
        let mut rec: SampleRecord = serde_json::from_str(&lines[1]).unwrap();
        rec.place_point = [1.5, 0.2];
        lines[1] = serde_json::to_string(&rec).unwrap();
        std::fs::write(&p, lines.join("\n")).unwrap();
        let err = Dataset::load(dir.path(), None, 8).unwrap_err().to_string();
        assert!(
            err.contains("line 2") && err.contains("place_point") && err.contains("1.5"),
            "{err}"
        );
        // Wrong image size against the manifest.
        let err = Dataset::load(dir.path(), Some(1), 8)
            .map(|_| ())
            .and_then(|_| {
                let m = dir.path().join("manifest.json");
                std::fs::write(
                    &m,
                    std::fs::read_to_string(&m)
                        .unwrap()
                        .replace("\"width\":32", "\"width\":40"),
                )
                .unwrap();
                Dataset::load(dir.path(), Some(1), 8).map(|_| ())
            });
        let err = err.unwrap_err().to_string();
        assert!(
            err.contains("image is 32x24, the manifest says 40x24"),
            "{err}"
        );
    }
}
