//! The training side of the generated data set: records read through
//! [`pvla_dataset`] (the one schema the WidowX sim's generator and the
//! synthetic writer write), with their images decoded and checked against the
//! manifest's size (8-bit RGB, 8-bit grey masks), and the synthetic writer.

use std::path::{Path, PathBuf};

use image::RgbImage;

use pvla_contracts::TextOutput;

use crate::error::{Result, TrainingError};
use pvla_grounding::metrics::Mask;
use pvla_grounding::model::{QueryTarget, SlotPhrasing};

pub use pvla_dataset::{CandidateRole, Distractor, Manifest, SampleRecord};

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
    /// The phrasing its queries are asked in; `None`: the paper's
    /// templates (what training uses).
    pub phrasing: Option<SlotPhrasing>,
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
        let manifest = Manifest::read(dir)?;
        let size = (manifest.width, manifest.height);
        let samples = pvla_dataset::read_records(dir, limit, waypoints)?
            .into_iter()
            .map(|(_, record)| {
                Ok(Sample {
                    image: load_rgb(&dir.join(&record.rgb), size)?,
                    source_mask: load_mask(&dir.join(&record.source_mask), size)?,
                    part_mask: load_mask(&dir.join(&record.part_mask), size)?,
                    goal_mask: load_mask(&dir.join(&record.goal_mask), size)?,
                    record,
                    phrasing: None,
                })
            })
            .collect::<Result<Vec<_>>>()?;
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
/// and a blue candidate source ("the blue cup"), at positions drawn from `seed`.
pub fn write_synthetic(dir: &Path, n: usize, width: u32, height: u32, seed: u64) -> Result<()> {
    use rand::{Rng, SeedableRng};
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    Manifest::new("pvla-training synthetic", seed, n, (width, height), None).create(dir)?;
    let mut records = pvla_dataset::RecordWriter::create(dir)?;
    let (w, h) = (width as f32, height as f32);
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
                let arc = 0.15 * (std::f32::consts::PI * f).sin();
                [
                    start[0] + f * (place[0] - start[0]),
                    (start[1] + f * (place[1] - start[1]) - arc).max(0.0),
                ]
            })
            .collect();
        let files = pvla_dataset::SampleFiles::for_id(id as u32);
        let save = |img: &image::DynamicImage, rel: &str| -> Result<()> {
            let p = dir.join(rel);
            img.save(&p).map_err(|e| TrainingError::Image {
                path: p.clone(),
                message: e.to_string(),
            })
        };
        save(&image::DynamicImage::ImageRgb8(rgb), &files.rgb)?;
        save(
            &image::DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(
                width,
                height,
                image::Luma([800u16]),
            )),
            &files.depth,
        )?;
        for (m, rel) in masks
            .iter()
            .zip([&files.source_mask, &files.part_mask, &files.goal_mask])
        {
            save(&image::DynamicImage::ImageLuma8(m.clone()), rel)?;
        }
        let rec = SampleRecord {
            id: id as u32,
            task: "carrot_on_plate".into(),
            instruction: "put carrot on plate".into(),
            source: "the red carrot".into(),
            goal: "the green plate".into(),
            rgb: files.rgb,
            depth: files.depth,
            source_mask: files.source_mask,
            part_mask: files.part_mask,
            goal_mask: files.goal_mask,
            pick_point: pick,
            source_bbox: src,
            part_bbox: part,
            goal_bbox: goal,
            place_point: place,
            trace,
            // Another thing to pick: the counterfactual check names it.
            distractors: vec![Distractor {
                description: "the blue cup".into(),
                bbox: dis,
                role: Some(CandidateRole::Source),
                instruction: Some("put the blue cup on plate".into()),
            }],
        };
        records.write(&rec)?;
    }
    Ok(records.finish()?)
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
                        .replace("\"width\": 32", "\"width\": 40"),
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
