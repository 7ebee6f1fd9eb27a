//! Per-expert training objectives on a batch of samples.
//!
//! Each function encodes the batch with the expert's LoRA state, runs its
//! head and returns the weighted loss of the paper's objective for that
//! expert. The text objective trains the backbone's LM head on Embodied-R1
//! formatted answers (the text-coordinate baseline and the backbone's
//! pre-training, since a random backbone has nothing to read out).

use candle_core::{D, DType, Device, IndexOp, Tensor};
use pvla_contracts::TextOutput;

use crate::dataset::Sample;
use crate::error::Result;
use crate::learner::Learner;
use pvla_backbone::tokenizer::{BOS, EOS, PAD};
use pvla_backbone::{BatchedOutput, Expert};
use pvla_grounding::heads::patch_index;
use pvla_grounding::losses::{self, LossWeights};
use pvla_grounding::metrics::Mask;
use pvla_grounding::model::{GroundingModel, HeadOutput, QueryTarget};
use pvla_grounding::text_baseline::{self, format_answer};
use pvla_grounding::typed::TypedHeads;

/// The queries of `batch` for expert `e` (see [`QueryTarget::for_expert`]).
pub fn prompts(batch: &[&Sample], e: Expert) -> Result<Vec<String>> {
    batch.iter().map(|s| query(s, Some(e))).collect()
}

/// The query of sample `s` for expert `e` (`None`: the text baseline).
pub fn query(s: &Sample, e: Option<Expert>) -> Result<String> {
    let r = &s.record;
    let target = QueryTarget::for_expert(e, r.id);
    let fields = (r.instruction.as_str(), r.source.as_str(), r.goal.as_str());
    Ok(match &s.phrasing {
        Some(phrasing) => target.phrased(phrasing, fields)?,
        None => target.query(fields.0, fields.1, fields.2)?,
    })
}

/// The normalized point a sample asks of expert `e` (`None`: the text
/// baseline): the pick point or the place point. A trace's point is its end.
pub fn target_point(s: &Sample, e: Option<Expert>) -> [f32; 2] {
    match QueryTarget::for_expert(e, s.record.id) {
        QueryTarget::Pick => s.record.pick_point,
        QueryTarget::Place => s.record.place_point,
        QueryTarget::Trace => s
            .record
            .trace
            .last()
            .copied()
            .unwrap_or(s.record.place_point),
    }
}

/// The region a point answer of expert `e` should fall in: the functional
/// part for a pick, the goal for a place (box and mask).
pub fn target_region(s: &Sample, e: Option<Expert>) -> ([f32; 4], &Mask) {
    match QueryTarget::for_expert(e, s.record.id) {
        QueryTarget::Pick => (s.record.part_bbox, &s.part_mask),
        QueryTarget::Place | QueryTarget::Trace => (s.record.goal_bbox, &s.goal_mask),
    }
}

fn points_tensor(points: &[[f32; 2]], device: &Device) -> Result<Tensor> {
    let flat: Vec<f32> = points.iter().flatten().copied().collect();
    Ok(Tensor::from_vec(flat, (points.len(), 2), device)?)
}

/// A mask sampled at heatmap cell (i, j) <- pixel (round(j (W-1)/(W_o-1)), round(i (H-1)/(H_o-1))).
pub fn mask_at_heatmap(mask: &Mask, h: usize, w: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(h * w);
    for i in 0..h {
        for j in 0..w {
            let u = j as f32 * (mask.width - 1) as f32 / (w - 1) as f32;
            let v = i as f32 * (mask.height - 1) as f32 / (h - 1) as f32;
            out.push(if mask.contains_pixel(u, v) { 1.0 } else { 0.0 });
        }
    }
    out
}

fn distractor_cells(s: &Sample, source: &[f32], h: usize, w: usize) -> Vec<f32> {
    let mut out = Vec::with_capacity(h * w);
    for i in 0..h {
        for j in 0..w {
            let p = [j as f32 / (w - 1) as f32, i as f32 / (h - 1) as f32];
            let inside = s
                .record
                .distractors
                .iter()
                .any(|d| pvla_grounding::metrics::point_in_box(p, d.bbox));
            out.push(if inside && source[i * w + j] == 0.0 {
                1.0
            } else {
                0.0
            });
        }
    }
    out
}

/// Every sample's other objects as boxes [B, K, 4] with a validity mask
/// [B, K] (K the most any sample has; a box that holds the sample's own
/// target point is not a negative, since boxes of neighbours may overlap).
fn negative_boxes(batch: &[&Sample], e: Expert, dev: &Device) -> Result<(Tensor, Tensor)> {
    let k = batch
        .iter()
        .map(|s| s.record.distractors.len())
        .max()
        .unwrap_or(0)
        .max(1);
    let mut boxes = Vec::with_capacity(batch.len() * k * 4);
    let mut valid = Vec::with_capacity(batch.len() * k);
    for s in batch {
        let target = target_point(s, Some(e));
        for i in 0..k {
            match s.record.distractors.get(i) {
                Some(d) if !pvla_grounding::metrics::point_in_box(target, d.bbox) => {
                    boxes.extend(d.bbox);
                    valid.push(1f32);
                }
                _ => {
                    boxes.extend([0f32; 4]);
                    valid.push(0.0);
                }
            }
        }
    }
    Ok((
        Tensor::from_vec(boxes, (batch.len(), k, 4), dev)?,
        Tensor::from_vec(valid, (batch.len(), k), dev)?,
    ))
}

/// The loss of expert `e` on `batch`, already weighted by the lambdas.
pub fn expert_loss(
    model: &GroundingModel,
    batch: &[&Sample],
    e: Expert,
    w: &LossWeights,
) -> Result<Tensor> {
    expert_loss_with(model, batch, e, w, true)
}

/// [`expert_loss`] for any [`Learner`]; with `through_backbone = false` the
/// encoding is detached, so backward stops at the adapter (a stage that
/// trains neither the backbone nor this expert's LoRA need not
/// differentiate through them).
pub fn expert_loss_with(
    model: &dyn Learner,
    batch: &[&Sample],
    e: Expert,
    w: &LossWeights,
    through_backbone: bool,
) -> Result<Tensor> {
    let enc = model.encode(batch, e, through_backbone)?;
    heads_loss(model.heads(), &enc, batch, e, w)
}

/// The loss of expert `e` on `batch` given its encoding `enc` (a live
/// encode or hidden states read from a [`crate::features::FeatureCache`]):
/// the heads' forward pass and the paper's weighted objective.
pub fn heads_loss(
    heads: &TypedHeads,
    enc: &BatchedOutput,
    batch: &[&Sample],
    e: Expert,
    w: &LossWeights,
) -> Result<Tensor> {
    let dev = enc.hidden.device();
    match heads.forward(enc, e)? {
        HeadOutput::Points { points: p, heatmap } => {
            let targets: Vec<[f32; 2]> = batch.iter().map(|s| target_point(s, Some(e))).collect();
            let target = points_tensor(&targets, dev)?;
            let mut loss = (losses::smooth_l1(&p, &target, w.smooth_l1_beta)? * w.pt)?;
            if let Some(logits) = heatmap
                && w.pt_heatmap > 0.0
            {
                let (_, h, wd) = logits.dims3()?;
                let gauss = losses::gaussian_targets(&targets, h, wd, w.gaussian_sigma, dev)?;
                loss = (loss + (losses::heatmap_cross_entropy(&logits, &gauss)? * w.pt_heatmap)?)?;
            }
            if w.r#box > 0.0 {
                let boxes: Vec<f32> = batch
                    .iter()
                    .flat_map(|s| target_region(s, Some(e)).0)
                    .collect();
                let boxes = Tensor::from_vec(boxes, (batch.len(), 4), dev)?;
                loss = (loss + (losses::box_distance(&p, &boxes)? * w.r#box)?)?;
            }
            if w.pt_negative > 0.0 {
                let (boxes, valid) = negative_boxes(batch, e, dev)?;
                loss = (loss + (losses::negative_box_depth(&p, &boxes, &valid)? * w.pt_negative)?)?;
            }
            Ok(loss)
        }
        HeadOutput::Heatmaps(logits) => {
            let (b, h, wd) = logits.dims3()?;
            let picks: Vec<[f32; 2]> = batch.iter().map(|s| s.record.pick_point).collect();
            let gauss = losses::gaussian_targets(&picks, h, wd, w.gaussian_sigma, dev)?;
            let mut part = Vec::new();
            let mut src = Vec::new();
            let mut dis = Vec::new();
            for s in batch {
                part.extend(mask_at_heatmap(&s.part_mask, h, wd));
                let sm = mask_at_heatmap(&s.source_mask, h, wd);
                dis.extend(distractor_cells(s, &sm, h, wd));
                src.extend(sm);
            }
            let part = Tensor::from_vec(part, (b, h, wd), dev)?;
            let src = Tensor::from_vec(src, (b, h, wd), dev)?;
            let dis = Tensor::from_vec(dis, (b, h, wd), dev)?;
            let hm = (losses::mse(&logits, &gauss)?
                + (losses::balanced_bce(&logits, &part)? * w.ofg_mask)?)?;
            let mut loss = (hm * w.ofg)?;
            if w.rank > 0.0 {
                loss = (loss + (losses::ranking(&logits, &src, &dis, w.rank_margin)? * w.rank)?)?;
            }
            if w.suppress > 0.0 {
                loss = (loss + (losses::suppression(&logits, &dis)? * w.suppress)?)?;
            }
            Ok(loss)
        }
        HeadOutput::Trajectories(t) => {
            let (_, n_t, _) = t.dims3()?;
            let mut flat = Vec::new();
            for s in batch {
                if s.record.trace.len() != n_t {
                    return Err(pvla_backbone::BackboneError::Shape {
                        what: format!("trace of sample {}", s.record.id),
                        got: vec![s.record.trace.len()],
                        expected: format!("{n_t} waypoints"),
                    }
                    .into());
                }
                flat.extend(s.record.trace.iter().flatten().copied());
            }
            let target = Tensor::from_vec(flat, (batch.len(), n_t, 2), dev)?;
            Ok((losses::smooth_l1(&t, &target, w.smooth_l1_beta)? * w.vtg)?)
        }
        HeadOutput::Attention(scores) => {
            // The visual tokens are row-major over F_vis's grid.
            let (_, _, gh, gw) = enc.visual_features.dims4()?;
            let grid = (gh, gw);
            let idx: Vec<u32> = batch
                .iter()
                .map(|s| patch_index(target_point(s, Some(e)), grid) as u32)
                .collect();
            let target = Tensor::from_vec(idx, batch.len(), dev)?;
            Ok((losses::cross_entropy(&scores, &target)? * w.aux)?)
        }
    }
}

/// The prompt and answer of the text baseline for one sample: the slot query
/// wrapped as by [`text_baseline::slot_prompt`], the answer its target point
/// in pixels (pick and place alternate, as in [`QueryTarget::for_expert`]).
pub fn text_example(s: &Sample) -> Result<(String, String)> {
    let (w, h) = s.image.dimensions();
    let p = target_point(s, None);
    let px = [
        f64::from(p[0]) * f64::from(w - 1),
        f64::from(p[1]) * f64::from(h - 1),
    ];
    Ok((
        text_baseline::slot_prompt(&query(s, None)?, TextOutput::Point),
        format_answer(&[px]),
    ))
}

/// Teacher-forced cross-entropy of the answer tokens (and EOS) given image and prompt.
pub fn text_loss(model: &GroundingModel, batch: &[&Sample]) -> Result<Tensor> {
    let bb = model.backbone();
    let tok = bb.tokenizer();
    let dev = model.device();
    let mut seqs = Vec::new();
    let mut starts = Vec::new();
    for s in batch {
        let (p, a) = text_example(s)?;
        let mut ids = tok.encode(&p);
        ids.push(BOS);
        starts.push(ids.len());
        ids.extend(tok.encode(&a));
        ids.push(EOS);
        seqs.push(ids);
    }
    let l = seqs.iter().map(Vec::len).max().unwrap_or(1);
    let n_vis = bb.visual_tokens();
    let mut ids = Vec::new();
    let mut targets = Vec::new();
    let mut mask = Vec::new();
    for (seq, &start) in seqs.iter().zip(&starts) {
        for j in 0..l {
            ids.push(*seq.get(j).unwrap_or(&PAD));
        }
        // Position n_vis + j predicts token j + 1; only answer tokens and EOS are supervised.
        for j in 0..l {
            let next = seq.get(j + 1).copied();
            let supervised = j + 1 >= start && next.is_some();
            targets.push(next.unwrap_or(PAD));
            mask.push(if supervised { 1f32 } else { 0.0 });
        }
    }
    let b = batch.len();
    let images: Vec<_> = batch.iter().map(|s| &s.image).collect();
    let img = bb.image_batch(&images)?;
    let ids = Tensor::from_vec(ids, (b, l), dev)?;
    let logits = bb.lm_logits(&img, &ids)?.i((.., n_vis.., ..))?; // [B, L, V]
    let logp = losses::log_softmax(&logits)?;
    let targets = Tensor::from_vec(targets, (b, l, 1), dev)?;
    let picked = logp.gather(&targets, D::Minus1)?.squeeze(D::Minus1)?;
    let mask = Tensor::from_vec(mask, (b, l), dev)?;
    let n = mask.sum_all()?.to_dtype(DType::F32)?.maximum(1.0)?;
    Ok(((picked * mask)?.sum_all()?.neg()? / n)?)
}
