//! Evaluation of typed heads and the text-coordinate baseline on a data set.
//!
//! Per head, on the target each sample asks of it
//! ([`pvla_grounding::model::QueryTarget::for_expert`]): a PLACE is scored on the goal
//! (PIB on `goal_bbox`, PIM on `goal_mask`), a PICK on the functional part
//! (PIB on `part_bbox`, PIM on `part_mask`); Pointing answers places, OFG
//! picks, the attention readout and the text baseline both, alternating. VTG
//! is scored on the trace (RMSE per coordinate, ADE, FDE in normalized
//! coordinates, and VABench-V RMSE/MAE). The text baseline's accuracy is
//! Embodied-R1's VABench-P rule (points inside the target box over all
//! predicted points, a parse failure counting as one missed point) and parse
//! failures are counted apart.

use std::collections::BTreeMap;
use std::fmt;

use serde::Serialize;

use crate::dataset::{CandidateRole, Sample};
use crate::error::{Result, TrainingError};
use crate::learner::{FrozenHeads, Learner};
use crate::objective::{target_region, text_example};
use pvla_backbone::Expert;
use pvla_grounding::metrics::{Rate, point_in_box, point_in_mask, trajectory_errors, vabench_v};
use pvla_grounding::model::{GroundingModel, Prediction, QueryTarget, SlotPhrasing};
use pvla_grounding::text_baseline::{Parsed, parse};
use pvla_grounding::typed::{HEADS_FILE, TypedHeads};

/// What `pvla eval` can score.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum HeadKind {
    /// A typed expert head.
    Typed(Expert),
    /// The text-coordinate baseline.
    Text,
}

impl HeadKind {
    /// Parses `pointing`, `ofg`, `vtg`, `attention` or `text`.
    pub fn parse(name: &str) -> Result<Self> {
        if name == "text" {
            return Ok(HeadKind::Text);
        }
        Expert::parse(name).map(HeadKind::Typed).map_err(|_| {
            pvla_backbone::BackboneError::Unknown {
                what: "head kind",
                name: name.to_string(),
                known: "pointing, ofg, vtg, attention, text".into(),
            }
            .into()
        })
    }

    /// The name.
    pub fn as_str(self) -> &'static str {
        match self {
            HeadKind::Typed(e) => e.as_str(),
            HeadKind::Text => "text",
        }
    }
}

/// Scores of one head.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct HeadReport {
    /// Head name.
    pub head: String,
    /// Samples scored.
    pub samples: usize,
    /// Point in box, percent.
    pub pib: Option<f64>,
    /// Point in mask, percent.
    pub pim: Option<f64>,
    /// Trajectory RMSE in x, y and overall (normalized).
    pub rmse: Option<[f64; 3]>,
    /// ADE (normalized).
    pub ade: Option<f64>,
    /// FDE (normalized).
    pub fde: Option<f64>,
    /// VABench-V RMSE and MAE (0..999 scale).
    pub vabench_v: Option<[f64; 2]>,
    /// Text baseline: VABench-P accuracy, percent.
    pub text_accuracy: Option<f64>,
    /// Text baseline: parse failures, percent of samples.
    pub parse_failure_rate: Option<f64>,
    /// Point heads: PIB and PIM per task (`Sample::record.task`).
    pub by_task: BTreeMap<String, PointScores>,
    /// Point heads: PIB and PIM per target size ([`TargetSize`]).
    pub by_size: BTreeMap<TargetSize, PointScores>,
    /// Point heads, on samples with a candidate of the asked role: the
    /// query naming that candidate instead ([`Counterfactual`]).
    pub counterfactual: Option<Counterfactual>,
}

/// The counterfactual check: for the same image, the query names another
/// candidate of the scene (another task's source for a pick, another
/// receptacle for a place, with the instruction that names it); a readout
/// that reads the words moves to that candidate.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Counterfactual {
    /// Samples with a candidate of the asked role.
    pub samples: usize,
    /// Percent of counterfactual readouts inside the named candidate's box.
    pub moved: f64,
    /// Percent still inside the original target's box (a text-blind readout
    /// stays there).
    pub stayed: f64,
}

/// PIB and PIM of one group of samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct PointScores {
    pub samples: usize,
    /// Point in box, percent.
    pub pib: f64,
    /// Point in mask, percent.
    pub pim: f64,
}

/// How large the scored target is against the backbone's visual token: the
/// longer side of its box in input pixels over the patch side. A target
/// inside one patch has no token of its own, so a head that reads patch
/// tokens only cannot place a point on it more precisely than the patch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetSize {
    /// Longer side below one patch.
    UnderOnePatch,
    /// One to two patches.
    OneToTwoPatches,
    /// Two patches or more.
    TwoPatchesOrMore,
}

impl TargetSize {
    /// The size class of the normalized box `bbox` on a `width` x `height`
    /// input with square patches of `patch` pixels.
    pub fn of(bbox: [f32; 4], width: u32, height: u32, patch: usize) -> TargetSize {
        let side = f64::from((bbox[2] - bbox[0]) * width as f32)
            .max(f64::from((bbox[3] - bbox[1]) * height as f32));
        let patches = side / patch.max(1) as f64;
        if patches < 1.0 {
            TargetSize::UnderOnePatch
        } else if patches < 2.0 {
            TargetSize::OneToTwoPatches
        } else {
            TargetSize::TwoPatchesOrMore
        }
    }

    pub fn as_str(self) -> &'static str {
        match self {
            TargetSize::UnderOnePatch => "< 1 patch",
            TargetSize::OneToTwoPatches => "1-2 patches",
            TargetSize::TwoPatchesOrMore => ">= 2 patches",
        }
    }
}

/// Running PIB and PIM of one group.
#[derive(Debug, Clone, Copy, Default)]
struct PointTally {
    pib: Rate,
    pim: Rate,
}

impl PointTally {
    fn record(&mut self, in_box: bool, in_mask: bool) {
        self.pib.record(in_box);
        self.pim.record(in_mask);
    }

    fn scores(&self) -> PointScores {
        PointScores {
            samples: self.pib.total,
            pib: self.pib.percent(),
            pim: self.pim.percent(),
        }
    }
}

/// Scores of several heads on the same samples.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct EvalReport {
    /// One row per head.
    pub heads: Vec<HeadReport>,
    /// The point heads again, the queries asked in each phrasing of the
    /// config's `phrasings` file.
    pub phrasings: Vec<PhrasingReport>,
}

/// Whether a phrasing family may be trained on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PhrasingSplit {
    /// Training may draw its queries from it.
    Train,
    /// Never trained on: what following a new phrasing is measured with.
    Heldout,
}

impl PhrasingSplit {
    pub fn as_str(self) -> &'static str {
        match self {
            PhrasingSplit::Train => "train",
            PhrasingSplit::Heldout => "heldout",
        }
    }
}

/// One `[[phrasing]]` of a phrasings file.
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhrasingFamily {
    pub name: String,
    pub split: PhrasingSplit,
    /// The PICK slot's template.
    pub pick: String,
    /// The PLACE slot's template.
    pub place: String,
}

impl PhrasingFamily {
    pub fn phrasing(&self) -> SlotPhrasing {
        SlotPhrasing {
            pick: self.pick.clone(),
            place: self.place.clone(),
        }
    }
}

#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct PhrasingsFile {
    phrasing: Vec<PhrasingFamily>,
}

/// Reads a phrasings file (`examples/phrasings/phrasings.toml`): every
/// family named once, every template one a contract could hold.
pub fn load_phrasings(path: &std::path::Path) -> Result<Vec<PhrasingFamily>> {
    let text = std::fs::read_to_string(path).map_err(|e| TrainingError::io(path, e))?;
    let bad = |message: String| pvla_backbone::BackboneError::Format {
        path: path.to_path_buf(),
        message,
    };
    let file: PhrasingsFile = toml::from_str(&text).map_err(|e| bad(e.to_string()))?;
    for (i, f) in file.phrasing.iter().enumerate() {
        if file.phrasing[..i].iter().any(|g| g.name == f.name) {
            return Err(bad(format!("phrasing `{}` is named twice", f.name)).into());
        }
        for template in [&f.pick, &f.place] {
            pvla_contracts::template::QueryTemplate::parse(
                template,
                &pvla_contracts::template::BUILTIN_VARIABLES,
            )
            .map_err(|e| bad(format!("phrasing `{}`: {e}", f.name)))?;
        }
    }
    Ok(file.phrasing)
}

/// The point heads' scores with the queries in one phrasing.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PhrasingReport {
    pub name: String,
    pub split: PhrasingSplit,
    pub heads: Vec<HeadReport>,
}

/// Scores `kinds` on `samples`, in batches of `batch` for the typed heads.
pub fn evaluate(
    model: &dyn Learner,
    samples: &[&Sample],
    kinds: &[HeadKind],
    batch: usize,
    max_new_tokens: usize,
) -> Result<EvalReport> {
    let mut report = EvalReport::default();
    for &k in kinds {
        report.heads.push(match k {
            HeadKind::Typed(e) => evaluate_expert(model, samples, e, batch.max(1))?,
            HeadKind::Text => {
                let embedded = model.embedded().ok_or_else(|| {
                    pvla_backbone::BackboneError::Unsupported(
                        "the text head is scored on the embedded backbone; a frozen backbone's text answers are the released model's (`pvla run examples/embodied_r1_text.toml`)".into(),
                    )
                })?;
                evaluate_text(embedded, samples, max_new_tokens)?
            }
        });
    }
    Ok(report)
}

/// The typed predictions of expert `e` for `batch` (base encodings: the
/// expert's own LoRA where the model has one).
pub fn predict(model: &dyn Learner, batch: &[&Sample], e: Expert) -> Result<Vec<Prediction>> {
    let enc = model.encode(batch, e, false)?;
    let out = model.heads().forward(&enc, e)?;
    let (_, _, gh, gw) = enc.visual_features.dims4()?;
    let image = batch
        .first()
        .map(|s| s.image.dimensions())
        .unwrap_or_default();
    Ok(TypedHeads::decode(&out, (gh, gw), image)?)
}

fn evaluate_expert(
    model: &dyn Learner,
    samples: &[&Sample],
    e: Expert,
    batch: usize,
) -> Result<HeadReport> {
    let mut all = PointTally::default();
    let mut by_task: BTreeMap<String, PointTally> = BTreeMap::new();
    let mut by_size: BTreeMap<TargetSize, PointTally> = BTreeMap::new();
    let patch = model.patch_px();
    let mut traj = [0f64; 5];
    let mut vab = [0f64; 2];
    for chunk in samples.chunks(batch) {
        for (s, pred) in chunk.iter().zip(predict(model, chunk, e)?) {
            let r = &s.record;
            match (&pred, e) {
                (Prediction::Trajectory(t), _) => {
                    let te = trajectory_errors(t, &r.trace)?;
                    for (acc, v) in traj
                        .iter_mut()
                        .zip([te.rmse_x, te.rmse_y, te.rmse, te.ade, te.fde])
                    {
                        *acc += v;
                    }
                    let (w, h) = s.image.dimensions();
                    let px = |t: &[[f32; 2]]| -> Vec<[f64; 2]> {
                        t.iter()
                            .map(|p| {
                                [
                                    f64::from(p[0]) * f64::from(w - 1),
                                    f64::from(p[1]) * f64::from(h - 1),
                                ]
                            })
                            .collect()
                    };
                    let (rm, ma) = vabench_v(&px(t), &px(&r.trace), w, h)?;
                    vab[0] += rm;
                    vab[1] += ma;
                }
                _ => {
                    let (bbox, mask) = target_region(s, Some(e));
                    let hit = (
                        point_in_box(pred.point(), bbox),
                        point_in_mask(pred.point(), mask),
                    );
                    let (w, h) = s.image.dimensions();
                    let size = TargetSize::of(bbox, w, h, patch);
                    for tally in [
                        &mut all,
                        by_task.entry(r.task.clone()).or_default(),
                        by_size.entry(size).or_default(),
                    ] {
                        tally.record(hit.0, hit.1);
                    }
                }
            }
        }
    }
    let n = samples.len();
    let mut rep = HeadReport {
        head: e.as_str().into(),
        samples: n,
        ..HeadReport::default()
    };
    if e != Expert::Vtg {
        rep.counterfactual = counterfactual(model, samples, e, batch)?;
    }
    if e == Expert::Vtg {
        let m = |v: f64| v / n.max(1) as f64;
        rep.rmse = Some([m(traj[0]), m(traj[1]), m(traj[2])]);
        rep.ade = Some(m(traj[3]));
        rep.fde = Some(m(traj[4]));
        rep.vabench_v = Some([m(vab[0]), m(vab[1])]);
    } else {
        rep.pib = Some(all.pib.percent());
        rep.pim = Some(all.pim.percent());
        rep.by_task = by_task.into_iter().map(|(k, t)| (k, t.scores())).collect();
        rep.by_size = by_size.into_iter().map(|(k, t)| (k, t.scores())).collect();
    }
    Ok(rep)
}

/// The sample with its query naming its first candidate of the role that
/// expert `e` is asked about, and that candidate's box; `None` without one.
pub fn counterfactual_sample(s: &Sample, e: Expert) -> Option<(Sample, [f32; 4])> {
    let target = QueryTarget::for_expert(Some(e), s.record.id);
    let role = match target {
        QueryTarget::Pick => CandidateRole::Source,
        QueryTarget::Place => CandidateRole::Goal,
        QueryTarget::Trace => return None,
    };
    let candidate = s.record.distractors.iter().find(|d| d.role == Some(role))?;
    let mut other = s.clone();
    other.record.instruction = candidate.instruction.clone()?;
    match role {
        CandidateRole::Source => other.record.source = candidate.description.clone(),
        CandidateRole::Goal => other.record.goal = candidate.description.clone(),
    }
    Some((other, candidate.bbox))
}

fn counterfactual(
    model: &dyn Learner,
    samples: &[&Sample],
    e: Expert,
    batch: usize,
) -> Result<Option<Counterfactual>> {
    let pairs: Vec<(&Sample, Sample, [f32; 4])> = samples
        .iter()
        .filter_map(|s| counterfactual_sample(s, e).map(|(c, b)| (*s, c, b)))
        .collect();
    if pairs.is_empty() {
        return Ok(None);
    }
    let (mut moved, mut stayed) = (Rate::default(), Rate::default());
    for chunk in pairs.chunks(batch) {
        let others: Vec<&Sample> = chunk.iter().map(|(_, c, _)| c).collect();
        for ((original, _, named), pred) in chunk.iter().zip(predict(model, &others, e)?) {
            moved.record(point_in_box(pred.point(), *named));
            stayed.record(point_in_box(
                pred.point(),
                target_region(original, Some(e)).0,
            ));
        }
    }
    Ok(Some(Counterfactual {
        samples: pairs.len(),
        moved: moved.percent(),
        stayed: stayed.percent(),
    }))
}

/// The text baseline's tallies.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct TextTally {
    /// Predicted points inside the box (VABench-P numerator).
    pub points_in_box: usize,
    /// Predicted points, a failure counting as one.
    pub points: usize,
    /// Outputs that yielded no point.
    pub failures: usize,
    /// Outputs scored.
    pub outputs: usize,
}

impl TextTally {
    /// Scores one output against a normalized box on a W x H image.
    pub fn record(&mut self, output: &str, bbox: [f32; 4], width: u32, height: u32) {
        self.outputs += 1;
        match parse(output) {
            Parsed::Points { points, .. } => {
                for p in points {
                    let n = [
                        (p[0] / f64::from(width - 1)) as f32,
                        (p[1] / f64::from(height - 1)) as f32,
                    ];
                    self.points += 1;
                    self.points_in_box += usize::from(point_in_box(n, bbox));
                }
            }
            Parsed::Failed(_) => {
                self.failures += 1;
                self.points += 1;
            }
        }
    }
}

fn evaluate_text(
    model: &GroundingModel,
    samples: &[&Sample],
    max_new_tokens: usize,
) -> Result<HeadReport> {
    let mut tally = TextTally::default();
    for s in samples {
        let (prompt, _) = text_example(s)?;
        let out = model.backbone().generate_with(
            &s.image,
            &prompt,
            pvla_backbone::embedded::DecodeOptions {
                max_new_tokens,
                ..Default::default()
            },
        )?;
        let (w, h) = s.image.dimensions();
        tally.record(&out.text, target_region(s, None).0, w, h);
    }
    let pct = |a: usize, b: usize| {
        if b == 0 {
            0.0
        } else {
            100.0 * a as f64 / b as f64
        }
    };
    Ok(HeadReport {
        head: "text".into(),
        samples: samples.len(),
        text_accuracy: Some(pct(tally.points_in_box, tally.points)),
        parse_failure_rate: Some(pct(tally.failures, tally.outputs)),
        ..HeadReport::default()
    })
}

impl fmt::Display for EvalReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let o = |v: Option<f64>, p: usize| v.map_or("-".to_string(), |x| format!("{x:.p$}"));
        writeln!(
            f,
            "{:<10} {:>6} {:>7} {:>7} {:>8} {:>8} {:>8} {:>7} {:>7} {:>9} {:>8} {:>8} {:>9}",
            "head",
            "n",
            "PIB%",
            "PIM%",
            "RMSE_x",
            "RMSE_y",
            "RMSE",
            "ADE",
            "FDE",
            "VAB-RMSE",
            "VAB-MAE",
            "text-acc%",
            "parse-fail%"
        )?;
        for r in &self.heads {
            writeln!(
                f,
                "{:<10} {:>6} {:>7} {:>7} {:>8} {:>8} {:>8} {:>7} {:>7} {:>9} {:>8} {:>8} {:>9}",
                r.head,
                r.samples,
                o(r.pib, 1),
                o(r.pim, 1),
                o(r.rmse.map(|v| v[0]), 4),
                o(r.rmse.map(|v| v[1]), 4),
                o(r.rmse.map(|v| v[2]), 4),
                o(r.ade, 4),
                o(r.fde, 4),
                o(r.vabench_v.map(|v| v[0]), 2),
                o(r.vabench_v.map(|v| v[1]), 2),
                o(r.text_accuracy, 1),
                o(r.parse_failure_rate, 1),
            )?;
        }
        // Per task and per target size, for the point heads that have them.
        for r in self.heads.iter().filter(|r| !r.by_task.is_empty()) {
            writeln!(f, "\n{} by task and target size:", r.head)?;
            let groups = r
                .by_task
                .iter()
                .map(|(k, v)| (k.as_str(), v))
                .chain(r.by_size.iter().map(|(k, v)| (k.as_str(), v)));
            for (group, v) in groups {
                writeln!(
                    f,
                    "  {group:<22} {:>6} {:>7.1} {:>7.1}",
                    v.samples, v.pib, v.pim
                )?;
            }
            if let Some(c) = &r.counterfactual {
                writeln!(
                    f,
                    "  counterfactual: {} samples naming another candidate: {:.1}% moved to it, {:.1}% stayed on the original target",
                    c.samples, c.moved, c.stayed
                )?;
            }
        }
        if !self.phrasings.is_empty() {
            writeln!(
                f,
                "\nby phrasing: PIB% per head (counterfactual: % moved to the named candidate / % stayed)"
            )?;
        }
        for p in &self.phrasings {
            write!(f, "  {:<18} {:<8}", p.name, p.split.as_str())?;
            for r in &p.heads {
                let c = r.counterfactual.map_or(String::new(), |c| {
                    format!(" ({:.1}/{:.1})", c.moved, c.stayed)
                });
                write!(f, "  {} {}{c}", r.head, o(r.pib, 1))?;
            }
            writeln!(f)?;
        }
        Ok(())
    }
}

/// `eval.toml`: what to score and on which data.
///
/// ```toml
/// checkpoint = "runs/demo/checkpoint"   # relative to this file
/// dataset = "data/test"
/// limit = 200                            # optional: first samples only
/// heads = ["pointing", "ofg", "vtg", "attention", "text"]
/// batch_size = 16
/// max_new_tokens = 32
/// ```
#[derive(Debug, Clone, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Checkpoint directory written by training.
    pub checkpoint: std::path::PathBuf,
    /// Data set directory.
    pub dataset: std::path::PathBuf,
    /// Score only the first samples.
    #[serde(default)]
    pub limit: Option<usize>,
    /// Head kinds to score.
    #[serde(default = "default_heads")]
    pub heads: Vec<String>,
    /// Batch size of the typed heads.
    #[serde(default = "default_batch")]
    pub batch_size: usize,
    /// Longest text answer.
    #[serde(default = "default_tokens")]
    pub max_new_tokens: usize,
    /// Score the point heads again in each phrasing of this file
    /// (`examples/phrasings/phrasings.toml`).
    #[serde(default)]
    pub phrasings: Option<std::path::PathBuf>,
}

fn default_heads() -> Vec<String> {
    ["pointing", "ofg", "vtg", "attention", "text"]
        .map(String::from)
        .to_vec()
}

fn default_batch() -> usize {
    16
}

fn default_tokens() -> usize {
    32
}

impl EvalConfig {
    /// Reads a TOML file; relative paths are resolved against its directory.
    pub fn load(path: &std::path::Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainingError::io(path, e))?;
        let mut cfg: EvalConfig =
            toml::from_str(&text).map_err(|e| pvla_backbone::BackboneError::Format {
                path: path.to_path_buf(),
                message: e.to_string(),
            })?;
        let base = path.parent().unwrap_or(std::path::Path::new("."));
        for p in [&mut cfg.checkpoint, &mut cfg.dataset]
            .into_iter()
            .chain(cfg.phrasings.as_mut())
        {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        Ok(cfg)
    }

    /// Loads the model and data and scores every head on the same samples.
    pub fn run(&self, device: &candle_core::Device) -> Result<EvalReport> {
        let kinds = self
            .heads
            .iter()
            .map(|h| HeadKind::parse(h))
            .collect::<Result<Vec<_>>>()?;
        // A frozen run's checkpoint holds heads.json; its cache sits beside it.
        let model: Box<dyn Learner> = if self.checkpoint.join(HEADS_FILE).is_file() {
            let cache = self.checkpoint.with_file_name("features");
            Box::new(FrozenHeads::load(&self.checkpoint, &cache, device)?)
        } else {
            Box::new(GroundingModel::load(&self.checkpoint, device)?)
        };
        let ds = crate::dataset::Dataset::load(
            &self.dataset,
            self.limit,
            model.heads_config().waypoints,
        )?;
        let samples: Vec<&Sample> = ds.samples.iter().collect();
        let mut report = evaluate(
            model.as_ref(),
            &samples,
            &kinds,
            self.batch_size,
            self.max_new_tokens,
        )?;
        let Some(path) = &self.phrasings else {
            return Ok(report);
        };
        let points: Vec<HeadKind> = kinds
            .iter()
            .copied()
            .filter(|k| matches!(k, HeadKind::Typed(e) if *e != Expert::Vtg))
            .collect();
        for family in load_phrasings(path)? {
            let phrased: Vec<Sample> = ds
                .samples
                .iter()
                .map(|s| Sample {
                    phrasing: Some(family.phrasing()),
                    ..s.clone()
                })
                .collect();
            let phrased: Vec<&Sample> = phrased.iter().collect();
            let scored = evaluate(model.as_ref(), &phrased, &points, self.batch_size, 0)?;
            report.phrasings.push(PhrasingReport {
                name: family.name,
                split: family.split,
                heads: scored.heads,
            });
        }
        Ok(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn target_size_is_the_longer_side_in_patches() {
        // 128x96 input, 16-pixel patches.
        let size = |b| TargetSize::of(b, 128, 96, 16);
        assert_eq!(size([0.5, 0.5, 0.6, 0.6]), TargetSize::UnderOnePatch); // 12.8 x 9.6 px
        assert_eq!(size([0.5, 0.5, 0.6, 0.7]), TargetSize::OneToTwoPatches); // 19.2 px tall
        assert_eq!(size([0.0, 0.0, 0.25, 0.1]), TargetSize::TwoPatchesOrMore); // 32 px wide
        assert_eq!(size([0.5, 0.5, 0.5, 0.5]), TargetSize::UnderOnePatch);
    }

    #[test]
    fn text_tally_counts_failures_apart_from_wrong_points() {
        let b = [0.5, 0.5, 1.0, 1.0];
        let mut t = TextTally::default();
        t.record(
            "<answer><point>[[80, 80], [10, 10]]</point></answer>",
            b,
            101,
            101,
        );
        t.record("no answer at all", b, 101, 101);
        t.record("<answer><point>[[90, 60]]</point></answer>", b, 101, 101);
        assert_eq!(
            t,
            TextTally {
                points_in_box: 2,
                points: 4,
                failures: 1,
                outputs: 3
            }
        );
    }
}
