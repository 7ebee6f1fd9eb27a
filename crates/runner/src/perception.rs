//! The perception side of a pipeline: the backbone and the typed heads its
//! slots read, bound and checked against the model that is loaded.
//!
//! A pipeline names heads by kind and size; the model directory says what was
//! trained. Binding checks the two agree (query count, heatmap size, waypoint
//! count, the LoRA state a head runs with) and reports a disagreement at the
//! head, so a pipeline never silently reads a head it did not describe.
//!
//! The backbone is whatever kind the pipeline names, found in
//! `pvla_grounding::readout`'s registry; nothing here is specific to one.
//! Each backbone resizes the observation as it was trained to (the embedded
//! one area-resamples to its input size, as the data set generator does;
//! Qwen2.5-VL runs its own preprocessing), and a backbone whose checkpoint
//! carries no typed heads runs text heads only. Text heads are the
//! Embodied-R1 baseline: the slot's query wrapped by
//! [`text_baseline::slot_prompt`], greedy decoding, and the reference parser,
//! the answer's pixels read in the backbone's own input frame; an answer that
//! does not parse is a failed reading, not a point.

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::time::Instant;

use candle_core::Device;
use pvla_backbone::Expert;
use pvla_contracts::{
    ContractsError, GeometryKind, HeadSpec, Heatmap, Pipeline, PipelineDiagnostic, RgbImage, Slot,
    TextOutput,
};
use pvla_grounding::model::{Phrasings, Prediction};
use pvla_grounding::readout::{self, BackboneInfo, CheckpointPaths, ReadoutModel, TypedHeadsInfo};
use pvla_grounding::text_baseline::{self, Parsed};

use crate::{Result, RunnerError};

/// How a pipeline head is read from the model.
#[derive(Debug, Clone, Copy, PartialEq)]
enum BoundHead {
    /// A typed head, with the backbone under `lora`'s LoRA state.
    Typed {
        expert: Expert,
        lora: Option<Expert>,
    },
    /// Text decoding, parsed into points.
    Text {
        output: TextOutput,
        max_new_tokens: usize,
    },
}

/// What a slot read from its head.
#[derive(Debug, Clone, PartialEq)]
pub struct Reading {
    /// The pipeline head read.
    pub head: String,
    /// What that head emitted.
    pub emitted: GeometryKind,
    /// The normalized image point the slot consumes (the point, the heatmap
    /// peak, a trajectory's last waypoint); `None` when a text answer gave none.
    pub point: Option<[f64; 2]>,
    pub heatmap: Option<Heatmap>,
    pub trajectory: Option<Vec<[f64; 2]>>,
    /// A text head's raw output.
    pub text: Option<String>,
    /// Why no point came out (a text answer that did not parse, or parsed
    /// outside the image).
    pub failure: Option<String>,
    /// Seconds from the query to the typed value (encode plus head, or
    /// decode plus parse).
    pub readout_s: f64,
}

/// A loaded backbone with the heads of a pipeline bound to it. The workers
/// of a run share one: a readout holds the model for its encode and head
/// (the backbone's own threads already use the cores), while the worlds
/// step in parallel.
pub struct Perception {
    model: Mutex<Box<dyn ReadoutModel>>,
    heads: BTreeMap<String, BoundHead>,
    unseen_phrasings: Vec<UnseenPhrasing>,
}

/// A slot whose template is none of the phrasings its head was trained
/// with: a warning, not an error (a model may follow a new phrasing; the
/// shipped one mostly does not, see examples/phrasings).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnseenPhrasing {
    pub slot: String,
    pub template: String,
    /// The trained template nearest to it (fewest words changed).
    pub nearest: String,
}

impl std::fmt::Display for UnseenPhrasing {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "slot `{}`: the template {:?} is none of the phrasings its head was trained with; \
             the nearest is {:?} (a model may not follow words it has not seen: \
             examples/phrasings/README.md)",
            self.slot, self.template, self.nearest
        )
    }
}

/// The slots of `pipeline` whose templates their heads were not trained
/// with, when the checkpoint records its phrasings.
fn unseen_phrasings(
    pipeline: &Pipeline,
    phrasings: Option<&Phrasings>,
    heads: &BTreeMap<String, BoundHead>,
) -> Vec<UnseenPhrasing> {
    let Some(phrasings) = phrasings else {
        return Vec::new();
    };
    let mut unseen = Vec::new();
    for slot in &pipeline.contract.slots {
        let trained = match heads.get(&slot.head) {
            Some(BoundHead::Typed { expert, .. }) => phrasings.of(*expert),
            // The text baseline learns both slots' queries.
            Some(BoundHead::Text { .. }) => phrasings.of(Expert::Attention),
            None => Vec::new(),
        };
        let template = slot.template.text();
        if trained.is_empty() || trained.contains(&template) {
            continue;
        }
        let nearest = trained
            .iter()
            .min_by_key(|t| words_changed(template, t))
            .expect("not empty");
        unseen.push(UnseenPhrasing {
            slot: slot.name.clone(),
            template: template.to_string(),
            nearest: nearest.to_string(),
        });
    }
    unseen
}

/// The word-level edit distance between two templates (case and
/// punctuation ignored): how many words to insert, drop or replace.
fn words_changed(a: &str, b: &str) -> usize {
    let words = |s: &str| -> Vec<String> {
        s.split_whitespace()
            .map(|w| {
                w.trim_matches(|c: char| c.is_ascii_punctuation() && c != '{' && c != '}')
                    .to_lowercase()
            })
            .filter(|w| !w.is_empty())
            .collect()
    };
    let (a, b) = (words(a), words(b));
    let mut previous: Vec<usize> = (0..=b.len()).collect();
    for (i, wa) in a.iter().enumerate() {
        let mut row = vec![i + 1];
        for (j, wb) in b.iter().enumerate() {
            let replace = previous[j] + usize::from(wa != wb);
            row.push(replace.min(previous[j + 1] + 1).min(row[j] + 1));
        }
        previous = row;
    }
    previous[b.len()]
}

impl Perception {
    /// Load the pipeline's backbone (any registered kind) and bind the heads
    /// its slots use.
    pub fn open(pipeline: &Pipeline) -> Result<Self> {
        let backbone = &pipeline.backbone;
        let registered = readout::find(backbone.kind()).map_err(|e| {
            ContractsError::from(
                PipelineDiagnostic::new(
                    backbone.kind.at.clone(),
                    format!("unknown kind `{}` in [backbone]", backbone.kind()),
                )
                .with_label("unknown kind")
                .with_help(e.to_string()),
            )
        })?;
        let dir = &backbone.checkpoint;
        let paths = CheckpointPaths {
            checkpoint: &dir.value,
            heads: backbone.heads.as_ref().map(|h| h.value.as_path()),
        };
        // The checkpoint alone first, then with the heads: a problem is
        // reported at the key that names it.
        let alone = CheckpointPaths {
            heads: None,
            ..paths
        };
        (registered.locate)(&alone).map_err(|e| ContractsError::at(&dir.at, e.to_string()))?;
        if let Some(h) = &backbone.heads {
            (registered.locate)(&paths).map_err(|e| ContractsError::at(&h.at, e.to_string()))?;
        }
        let model = (registered.open)(&paths, &Device::Cpu)?;
        let camera = &pipeline.camera.camera;
        let typed = model.typed(camera.width(), camera.height())?;
        let mut heads = BTreeMap::new();
        for slot in &pipeline.contract.slots {
            let head = pipeline
                .heads
                .get(&slot.head)
                .expect("the contracts crate checks that a slot's head is declared");
            let bound = match &typed {
                Some(info) => bind(info, &head.name, &head.spec)?,
                None => bind_text_only(backbone.kind(), &head.name, &head.spec)?,
            };
            heads.insert(slot.head.clone(), bound);
        }
        let unseen_phrasings = unseen_phrasings(
            pipeline,
            typed.as_ref().and_then(|t| t.phrasings.as_ref()),
            &heads,
        );
        for unseen in &unseen_phrasings {
            tracing::warn!("{unseen}");
        }
        Ok(Perception {
            model: Mutex::new(model),
            heads,
            unseen_phrasings,
        })
    }

    /// The slots whose templates their heads were not trained with.
    pub fn unseen_phrasings(&self) -> &[UnseenPhrasing] {
        &self.unseen_phrasings
    }

    /// What the backbone reports for a `width` x `height` observation.
    pub fn backbone_info(&self, width: u32, height: u32) -> Result<BackboneInfo> {
        Ok(self.model()?.info(width, height)?)
    }

    /// The model, for one readout at a time.
    fn model(&self) -> Result<std::sync::MutexGuard<'_, Box<dyn ReadoutModel>>> {
        self.model.lock().map_err(|_| RunnerError::Head {
            head: "(backbone)".into(),
            message: "unusable: another worker's readout panicked while holding it".into(),
        })
    }

    /// Read `slot`'s head for `query` on `image` (any size; the backbone
    /// resizes it).
    pub fn read(&self, slot: &Slot, image: &RgbImage, query: &str) -> Result<Reading> {
        let bound = *self
            .heads
            .get(&slot.head)
            .ok_or_else(|| RunnerError::Head {
                head: slot.head.clone(),
                message: "not bound: Perception::open was given another pipeline".into(),
            })?;
        let model = self.model()?;
        let started = Instant::now();
        let mut reading = Reading {
            head: slot.head.clone(),
            emitted: slot.emits.kind(),
            point: None,
            heatmap: None,
            trajectory: None,
            text: None,
            failure: None,
            readout_s: 0.0,
        };
        match bound {
            BoundHead::Typed { expert, lora } => {
                let prediction = model.read_typed(image, query, expert, lora)?;
                reading.readout_s = started.elapsed().as_secs_f64();
                fill_typed(&mut reading, prediction);
            }
            BoundHead::Text {
                output,
                max_new_tokens,
            } => {
                let prompt = text_baseline::slot_prompt(query, output);
                let text = model.generate(image, &prompt, max_new_tokens)?;
                reading.readout_s = started.elapsed().as_secs_f64();
                // Text coordinates are pixels of the backbone's own input.
                let frame = model.info(image.width, image.height)?.text_frame;
                fill_text(&mut reading, &text, frame, slot);
                reading.text = Some(text);
            }
        }
        Ok(reading)
    }
}

/// A point slot reads a heatmap through its peak and a trajectory slot the
/// whole trajectory; the contracts crate allows no other pairing.
fn fill_typed(reading: &mut Reading, prediction: Prediction) {
    let f = |p: [f32; 2]| [f64::from(p[0]), f64::from(p[1])];
    match prediction {
        Prediction::Point(p) => reading.point = Some(f(p)),
        Prediction::Heatmap { logits, peak } => {
            let height = logits.len();
            let width = logits.first().map_or(0, Vec::len);
            reading.heatmap = Some(Heatmap {
                height,
                width,
                data: logits.concat(),
            });
            reading.point = Some(f(peak));
        }
        Prediction::Trajectory(t) => {
            let t: Vec<[f64; 2]> = t.into_iter().map(f).collect();
            reading.point = t.last().copied();
            reading.trajectory = Some(t);
        }
    }
}

fn fill_text(reading: &mut Reading, text: &str, (w, h): (u32, u32), slot: &Slot) {
    let points = match text_baseline::parse(text) {
        Parsed::Points { points, .. } => points,
        Parsed::Failed(why) => {
            reading.failure = Some(format!("text answer did not parse ({why:?})"));
            return;
        }
    };
    let normalized: Vec<[f64; 2]> = points
        .iter()
        .map(|p| [p[0] / f64::from(w - 1), p[1] / f64::from(h - 1)])
        .collect();
    if let Some((p, n)) = points
        .iter()
        .zip(&normalized)
        .find(|(_, n)| !(0.0..=1.0).contains(&n[0]) || !(0.0..=1.0).contains(&n[1]))
    {
        reading.failure = Some(format!(
            "text point ({}, {}) lies outside the {w}x{h} input image (normalized {:?})",
            p[0], p[1], n
        ));
        return;
    }
    if slot.consumes == GeometryKind::Trajectory {
        reading.point = normalized.last().copied();
        reading.trajectory = Some(normalized);
    } else {
        // Embodied-R1's point answers may list several; the first is the target.
        reading.point = normalized.first().copied();
    }
}

fn head_error(head: &str, message: String) -> RunnerError {
    RunnerError::Head {
        head: head.to_string(),
        message,
    }
}

/// A backbone without typed heads runs text heads only.
fn bind_text_only(kind: &str, name: &str, spec: &HeadSpec) -> Result<BoundHead> {
    match spec {
        HeadSpec::Text {
            output,
            max_new_tokens,
            lora: None,
        } => Ok(BoundHead::Text {
            output: *output,
            max_new_tokens: *max_new_tokens as usize,
        }),
        HeadSpec::Text { lora: Some(l), .. } => Err(head_error(
            name,
            format!("lora `{l}`: text heads decode with the base weights of `{kind}`"),
        )),
        other => Err(head_error(
            name,
            format!(
                "a `{}` head needs head weights trained on {kind} hidden states, and this `{kind}` checkpoint carries none: name heads trained on it with [backbone] heads (`pvla train` with [backbone] kind = \"{kind}\" writes them), or read `text` heads (the Embodied-R1 baseline)",
                other.kind()
            ),
        )),
    }
}

/// Check a pipeline head against the model's typed heads and decide how to read it.
fn bind(info: &TypedHeadsInfo, name: &str, spec: &HeadSpec) -> Result<BoundHead> {
    let lora = |lora: Option<&str>| -> Result<Option<Expert>> {
        lora.map(|l| {
            Expert::parse(l)
                .ok()
                .filter(|e| info.loras.contains(e))
                .ok_or_else(|| {
                    head_error(
                        name,
                        format!(
                            "lora `{l}` is not a LoRA state of this model (it has {})",
                            names(&info.loras)
                        ),
                    )
                })
        })
        .transpose()
    };
    let expert = |e: Expert| -> Result<Expert> {
        if info.experts.contains(&e) {
            Ok(e)
        } else {
            Err(head_error(
                name,
                format!(
                    "the model has no trained `{e}` head (it has {})",
                    names(&info.experts)
                ),
            ))
        }
    };
    let queries = |q: u32| -> Result<()> {
        let have = info.queries;
        if q as usize == have {
            Ok(())
        } else {
            Err(head_error(
                name,
                format!("queries = {q}, but the model's adapter was trained with {have} queries"),
            ))
        }
    };
    Ok(match spec {
        HeadSpec::Pointing {
            queries: q,
            lora: l,
        } => {
            queries(*q)?;
            BoundHead::Typed {
                expert: expert(Expert::Pointing)?,
                lora: lora(l.as_deref())?,
            }
        }
        HeadSpec::Ofg {
            queries: q,
            lora: l,
            heatmap_height,
            heatmap_width,
        } => {
            queries(*q)?;
            let (mh, mw) = info.ofg_heatmap;
            if (*heatmap_height as usize, *heatmap_width as usize) != (mh, mw) {
                return Err(head_error(
                    name,
                    format!(
                        "heatmap = [{heatmap_height}, {heatmap_width}], but the model's OFG decoder emits [{mh}, {mw}]"
                    ),
                ));
            }
            BoundHead::Typed {
                expert: expert(Expert::Ofg)?,
                lora: lora(l.as_deref())?,
            }
        }
        HeadSpec::Vtg { waypoints, lora: l } => {
            if *waypoints as usize != info.waypoints {
                return Err(head_error(
                    name,
                    format!(
                        "waypoints = {waypoints}, but the model's VTG head emits {}",
                        info.waypoints
                    ),
                ));
            }
            BoundHead::Typed {
                expert: expert(Expert::Vtg)?,
                lora: lora(l.as_deref())?,
            }
        }
        HeadSpec::Attention { lora: l } => BoundHead::Typed {
            expert: expert(Expert::Attention)?,
            lora: lora(l.as_deref())?,
        },
        HeadSpec::Text {
            output,
            max_new_tokens,
            lora: l,
        } => {
            if let Some(l) = l {
                return Err(head_error(
                    name,
                    format!(
                        "lora `{l}`: text heads decode with the backbone's base weights (the embedded language head was trained that way)"
                    ),
                ));
            }
            BoundHead::Text {
                output: *output,
                max_new_tokens: *max_new_tokens as usize,
            }
        }
    })
}

fn names(experts: &[Expert]) -> String {
    if experts.is_empty() {
        return "none".into();
    }
    experts
        .iter()
        .map(|e| e.as_str())
        .collect::<Vec<_>>()
        .join(", ")
}

#[cfg(test)]
mod tests {
    use super::words_changed;

    #[test]
    fn words_changed_counts_words_not_case_or_punctuation() {
        let pick = "{instruction}. Pick up {source}.";
        assert_eq!(words_changed(pick, pick), 0);
        assert_eq!(words_changed("{INSTRUCTION} pick UP {source}", pick), 0);
        // "Pick up {source}." drops one word; "Grab {source}." also replaces one.
        assert_eq!(words_changed("Pick up {source}.", pick), 1);
        assert_eq!(words_changed("Grab {source}.", pick), 3);
        let place = "{instruction}. Place it on {goal}.";
        assert!(
            words_changed("Set it on {goal}.", place) < words_changed("Set it on {goal}.", pick)
        );
    }
}
