//! Typed spatial heads (paper, Method 3.2).
//!
//! * [`PointingHead`]: a pointer query attends over G_pt, then
//!   `(x, y) = sigmoid(W_p LN(z) + b_p)`; it also carries the GRPO policy's
//!   log standard deviation `s` (sigma = exp(s)). With `pointing_upsample >
//!   0` (our extension, the pixel path) `LN(z)` conditions a heatmap decoder
//!   of the OFG design instead and the point is the heatmap's soft-argmax.
//! * [`OfgHead`]: FiLM of F_vis by g_ofg, `F' = gamma(g) * F_vis + beta(g)`
//!   with `gamma = 1 + W_gamma g` (identity at initialisation), then a
//!   convolutional decoder to heatmap logits at `upsample` times the patch grid.
//!   With `ofg_pixel_channels > 0` the decoder also reads the input image
//!   through a small convolutional skip at the heatmap's resolution (a U-Net
//!   style shortcut): F_vis alone is one vector per 16x16 patch, too coarse
//!   for a contact point on a spoon handle a few pixels wide.
//!   With `ofg_match_maps = m > 0` (our extension) m maps
//!   `M_k(i, j) = <W_m,k g, F_vis(i, j)> / sqrt(C)` join F' at the decoder's
//!   input: FiLM scales each channel alike at every location, so on its own
//!   it can say which features matter but not which of two similar objects is
//!   meant; a match map scores each patch against the query directly.
//!   With `ofg_pixel_match_maps = n > 0` as well (our extension) n maps
//!   `P_k(i, j) = <W_p,k g, S(i, j)> / sqrt(k_s)` score the pixel skip's
//!   features S at the heatmap's resolution against the query, and join the
//!   skip at the fuse: a patch (16 pixels) holds two or three small objects
//!   of a crowded scene, whose names F_vis alone cannot tell apart inside
//!   it, while their pixels differ (a red can, a blue box).
//!   The peak (i*, j*) maps to (j*/(W_o-1), i*/(H_o-1)).
//! * [`VtgHead`]: T learned waypoint queries plus fixed sinusoidal temporal
//!   encodings attend H_mm directly; `tau_t = sigmoid(W_tau z_t + b_tau)`.
//! * [`attention_readout`]: the ablation baseline, the argmax of one adapter
//!   query's attention over the visual tokens, mapped to that patch's centre.
//!
//! Tensor names (`head_{expert}.safetensors`):
//! pointing: `pointer_query` [1, d], `w_q.weight`, `w_k.weight`, `w_v.weight`
//! [d, d], `ln.{weight,bias}` [d], `proj.{weight [2, d], bias [2]}`, `log_sigma` [2]
//! (the pixel path: `heatmap.*`, the OFG decoder's tensors, instead of `proj`);
//! ofg: `film.{weight [2C, d], bias [2C]}`, `conv1.{weight [c, C, 3, 3], bias}`,
//! `conv2.{weight [c, c, 3, 3], bias}`, `out.{weight [1, c, 1, 1], bias [1]}`,
//! and with a pixel skip of k channels `pixel_stem.{weight [k, 3, 3, 3], bias}`,
//! `pixel_conv.{weight [k, k, 3, 3], bias}`, `fuse.{weight [c, c + k, 3, 3], bias}`;
//! with m query match maps `match.weight` [m C, d] and `conv1.weight` [c, C + m, 3, 3];
//! with n pixel match maps `pixel_match.weight` [n k, d] and `fuse.weight` [c, c + k + n, 3, 3];
//! vtg: `queries` [T, d_v], `w_q.weight` [d_v, d_v], `w_k.weight`, `w_v.weight`
//! [d_v, D], `proj.{weight [2, d_v], bias [2]}`.

use candle_core::{D, DType, Device, IndexOp, Module, Tensor};
use candle_nn::{Conv2d, Conv2dConfig, Linear, VarBuilder};
use pvla_geometry::HeatmapPeak;
use serde::{Deserialize, Serialize};

use crate::error::{GroundingError, Result};
use pvla_backbone::layers::{LayerNorm, key_padding_mask, softmax};

/// Sizes of the heads.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadsConfig {
    /// OFG decoder channels.
    pub ofg_channels: usize,
    /// OFG heatmap resolution as a multiple of the patch grid (H_o = s h, W_o = s w).
    pub ofg_upsample: usize,
    /// Channels of the OFG decoder's pixel skip (0: none, F_vis only). The
    /// input image size must then be a multiple of the heatmap size.
    #[serde(default)]
    pub ofg_pixel_channels: usize,
    /// VTG waypoints T.
    pub waypoints: usize,
    /// VTG attention width d_v.
    pub vtg_dim: usize,
    /// VTG attention heads.
    pub vtg_heads: usize,
    /// Initial GRPO log standard deviation s.
    pub initial_log_sigma: f64,
    /// Pointing's pixel path (our extension of the paper): 0 is the paper's
    /// head, a linear map of the pointer readout to (x, y); k > 0 decodes the
    /// readout into a heatmap at k times the patch grid (the OFG decoder's
    /// design, FiLM-conditioned on the readout) and reads the point as its
    /// soft-argmax, so a goal smaller than a patch can still be located.
    #[serde(default)]
    pub pointing_upsample: usize,
    /// Channels of that decoder.
    #[serde(default = "default_decoder_channels")]
    pub pointing_channels: usize,
    /// Channels of its pixel skip (0: none); as `ofg_pixel_channels`.
    #[serde(default)]
    pub pointing_pixel_channels: usize,
    /// Query match maps of the OFG decoder (0: none, FiLM only; our
    /// extension): k maps `<W_m,k g, F_vis(i, j)>` that score each patch
    /// against the query, so the words can say *where*, not only which
    /// channels matter (FiLM is the same at every location).
    #[serde(default)]
    pub ofg_match_maps: usize,
    /// As `ofg_match_maps`, for Pointing's pixel path.
    #[serde(default)]
    pub pointing_match_maps: usize,
    /// Query match maps of the OFG decoder's pixel skip (0: none; our
    /// extension, needs `ofg_pixel_channels > 0`): n maps `<W_p,k g, S(i, j)>`
    /// that score the skip's features at the heatmap's resolution against
    /// the query, so the words can pick one of several objects inside a
    /// patch by how it looks.
    #[serde(default)]
    pub ofg_pixel_match_maps: usize,
}

fn default_decoder_channels() -> usize {
    32
}

impl Default for HeadsConfig {
    fn default() -> Self {
        Self {
            ofg_channels: 32,
            ofg_upsample: 4,
            ofg_pixel_channels: 0,
            waypoints: 8,
            vtg_dim: 128,
            vtg_heads: 4,
            initial_log_sigma: -3.0,
            pointing_upsample: 0,
            pointing_channels: default_decoder_channels(),
            pointing_pixel_channels: 0,
            ofg_match_maps: 0,
            pointing_match_maps: 0,
            ofg_pixel_match_maps: 0,
        }
    }
}

impl HeadsConfig {
    /// Rejects sizes the heads cannot be built with.
    pub fn validate(&self) -> Result<()> {
        if self.ofg_upsample == 0 {
            return Err(GroundingError::config(
                "heads.ofg_upsample",
                self.ofg_upsample,
                "must be at least 1",
            ));
        }
        if self.waypoints < 2 {
            return Err(GroundingError::config(
                "heads.waypoints",
                self.waypoints,
                "must be at least 2",
            ));
        }
        if self.ofg_pixel_match_maps > 0 && self.ofg_pixel_channels == 0 {
            return Err(GroundingError::config(
                "heads.ofg_pixel_match_maps",
                self.ofg_pixel_match_maps,
                "needs the pixel skip it scores (heads.ofg_pixel_channels > 0)",
            ));
        }
        if self.vtg_heads == 0 || !self.vtg_dim.is_multiple_of(self.vtg_heads) {
            return Err(GroundingError::config(
                "heads.vtg_dim",
                self.vtg_dim,
                &format!("must be divisible by the {} heads", self.vtg_heads),
            ));
        }
        Ok(())
    }
}

/// How the Pointing head turns its readout into a point.
#[derive(Debug, Clone)]
enum PointReadout {
    /// The paper's: LN -> linear -> sigmoid.
    Linear(Linear),
    /// The pixel path: a heatmap decoded from the readout, read by soft-argmax.
    Heatmap(Box<HeatmapDecoder>),
}

/// What the Pointing head gives: points [B, 2] in [0, 1] and, on the pixel
/// path, the heatmap logits [B, H_o, W_o] they were read from.
#[derive(Debug, Clone)]
pub struct PointOutput {
    pub points: Tensor,
    pub heatmap: Option<Tensor>,
}

/// Pointer query -> attention over G_pt -> LN -> linear -> sigmoid (or, on
/// the pixel path, -> heatmap decoder -> soft-argmax).
#[derive(Debug, Clone)]
pub struct PointingHead {
    pointer_query: Tensor,
    w_q: Linear,
    w_k: Linear,
    w_v: Linear,
    ln: LayerNorm,
    readout: PointReadout,
    log_sigma: Tensor,
}

impl PointingHead {
    /// A head over grounded tokens of width `dim`; the pixel path decodes
    /// F_vis of `visual_channels` channels.
    pub fn new(
        cfg: &HeadsConfig,
        dim: usize,
        visual_channels: usize,
        vb: VarBuilder,
    ) -> Result<Self> {
        let readout = match cfg.pointing_upsample {
            0 => PointReadout::Linear(candle_nn::linear(dim, 2, vb.pp("proj"))?),
            upsample => PointReadout::Heatmap(Box::new(HeatmapDecoder::new(
                DecoderSize {
                    query: dim,
                    visual: visual_channels,
                    channels: cfg.pointing_channels,
                    upsample,
                    pixel_channels: cfg.pointing_pixel_channels,
                    match_maps: cfg.pointing_match_maps,
                    pixel_match_maps: 0,
                },
                vb.pp("heatmap"),
            )?)),
        };
        Ok(Self {
            pointer_query: vb.get_with_hints(
                (1, dim),
                "pointer_query",
                candle_nn::Init::Randn {
                    mean: 0.0,
                    stdev: 1.0,
                },
            )?,
            w_q: candle_nn::linear_no_bias(dim, dim, vb.pp("w_q"))?,
            w_k: candle_nn::linear_no_bias(dim, dim, vb.pp("w_k"))?,
            w_v: candle_nn::linear_no_bias(dim, dim, vb.pp("w_v"))?,
            ln: LayerNorm::new(dim, vb.pp("ln"))?,
            readout,
            log_sigma: vb.get_with_hints(
                2,
                "log_sigma",
                candle_nn::Init::Const(cfg.initial_log_sigma),
            )?,
        })
    }

    /// G_pt [B, n_q, d] (and, for the pixel path, F_vis [B, C, h, w] and the
    /// input images) -> points [B, 2] in [0, 1].
    pub fn forward(
        &self,
        grounded: &Tensor,
        visual: &Tensor,
        pixels: Option<&Tensor>,
    ) -> Result<PointOutput> {
        let d = grounded.dim(D::Minus1)?;
        let q = self.w_q.forward(&self.pointer_query)?; // [1, d]
        let k = self.w_k.forward(grounded)?; // [B, n, d]
        let v = self.w_v.forward(grounded)?;
        let a = softmax(&(k.broadcast_matmul(&q.t()?)?.transpose(1, 2)? / (d as f64).sqrt())?)?; // [B, 1, n]
        let z = self.ln.forward(&a.matmul(&v)?.squeeze(1)?)?; // [B, d]
        match &self.readout {
            PointReadout::Linear(proj) => Ok(PointOutput {
                points: candle_nn::ops::sigmoid(&proj.forward(&z)?)?,
                heatmap: None,
            }),
            PointReadout::Heatmap(decoder) => {
                let logits = decoder.forward(visual, &z, pixels, "Pointing")?;
                Ok(PointOutput {
                    points: soft_argmax(&logits)?,
                    heatmap: Some(logits),
                })
            }
        }
    }

    /// s, the GRPO policy's log standard deviation [2].
    pub fn log_sigma(&self) -> &Tensor {
        &self.log_sigma
    }
}

/// The expected normalized cell of each heatmap's softmax: logits
/// [B, H_o, W_o] -> points [B, 2] (x = j / (W_o - 1), y = i / (H_o - 1)),
/// differentiable, inside [0, 1].
pub fn soft_argmax(logits: &Tensor) -> Result<Tensor> {
    let (b, h, w) = logits.dims3()?;
    if h < 2 || w < 2 {
        return Err(pvla_backbone::BackboneError::Shape {
            what: "Pointing heatmap".into(),
            got: logits.dims().to_vec(),
            expected: "[B, H_o, W_o] with both sides at least 2".into(),
        }
        .into());
    }
    let p = candle_nn::ops::softmax(&logits.reshape((b, h * w))?, D::Minus1)?;
    let dev = logits.device();
    let xs: Vec<f32> = (0..h * w)
        .map(|c| (c % w) as f32 / (w - 1) as f32)
        .collect();
    let ys: Vec<f32> = (0..h * w)
        .map(|c| (c / w) as f32 / (h - 1) as f32)
        .collect();
    let coords = Tensor::stack(
        &[
            Tensor::from_vec(xs, h * w, dev)?,
            Tensor::from_vec(ys, h * w, dev)?,
        ],
        1,
    )?; // [H_o W_o, 2]
    Ok(p.matmul(&coords)?)
}

/// The OFG decoder's shortcut from the input pixels.
#[derive(Debug, Clone)]
struct PixelSkip {
    stem: Conv2d,
    conv: Conv2d,
    /// The query match maps of the skip's features, with their number.
    matcher: Option<(Linear, usize)>,
    fuse: Conv2d,
}

/// The sizes of a [`HeatmapDecoder`].
#[derive(Debug, Clone, Copy)]
struct DecoderSize {
    /// Width of the conditioning vector g.
    query: usize,
    /// Channels of F_vis.
    visual: usize,
    /// Decoder channels.
    channels: usize,
    /// Heatmap resolution as a multiple of the patch grid.
    upsample: usize,
    /// Channels of the pixel skip (0: none).
    pixel_channels: usize,
    /// Query match maps (0: none).
    match_maps: usize,
    /// Query match maps of the pixel skip (0: none).
    pixel_match_maps: usize,
}

/// FiLM-modulated convolutional heatmap decoder (OFG's, and Pointing's pixel
/// path), optionally with query match maps beside the modulated features.
#[derive(Debug, Clone)]
struct HeatmapDecoder {
    film: Linear,
    matcher: Option<Linear>,
    match_maps: usize,
    conv1: Conv2d,
    conv2: Conv2d,
    out: Conv2d,
    pixel_skip: Option<PixelSkip>,
    channels: usize,
    upsample: usize,
}

impl HeatmapDecoder {
    fn new(size: DecoderSize, vb: VarBuilder) -> Result<Self> {
        let pad = Conv2dConfig {
            padding: 1,
            ..Default::default()
        };
        let c = size.channels;
        Ok(Self {
            film: candle_nn::linear(size.query, 2 * size.visual, vb.pp("film"))?,
            matcher: match size.match_maps {
                0 => None,
                k => Some(candle_nn::linear_no_bias(
                    size.query,
                    k * size.visual,
                    vb.pp("match"),
                )?),
            },
            match_maps: size.match_maps,
            conv1: candle_nn::conv2d(size.visual + size.match_maps, c, 3, pad, vb.pp("conv1"))?,
            conv2: candle_nn::conv2d(c, c, 3, pad, vb.pp("conv2"))?,
            pixel_skip: match size.pixel_channels {
                0 => None,
                k => Some(PixelSkip {
                    stem: candle_nn::conv2d(3, k, 3, pad, vb.pp("pixel_stem"))?,
                    conv: candle_nn::conv2d(k, k, 3, pad, vb.pp("pixel_conv"))?,
                    matcher: match size.pixel_match_maps {
                        0 => None,
                        n => Some((
                            candle_nn::linear_no_bias(size.query, n * k, vb.pp("pixel_match"))?,
                            n,
                        )),
                    },
                    fuse: candle_nn::conv2d(
                        c + k + size.pixel_match_maps,
                        c,
                        3,
                        pad,
                        vb.pp("fuse"),
                    )?,
                }),
            },
            // The logit layer starts at zero: a random one makes the first steps'
            // large MSE gradients drive the GELU decoder into its flat negative range.
            out: Conv2d::new(
                vb.pp("out")
                    .get_with_hints((1, c, 1, 1), "weight", candle_nn::init::ZERO)?,
                Some(
                    vb.pp("out")
                        .get_with_hints(1, "bias", candle_nn::init::ZERO)?,
                ),
                Conv2dConfig::default(),
            ),
            channels: size.visual,
            upsample: size.upsample,
        })
    }

    /// F_vis [B, C, h, w], g [B, d] and, for a decoder with a pixel skip,
    /// the input images [B, 3, H, W] -> heatmap logits [B, s h, s w];
    /// `head` names the head in errors.
    fn forward(
        &self,
        visual: &Tensor,
        pooled: &Tensor,
        pixels: Option<&Tensor>,
        head: &str,
    ) -> Result<Tensor> {
        let (b, c, h, w) = visual.dims4()?;
        if c != self.channels {
            return Err(pvla_backbone::BackboneError::Shape {
                what: "F_vis".into(),
                got: visual.dims().to_vec(),
                expected: format!("[B, {}, h, w]", self.channels),
            }
            .into());
        }
        let film = self.film.forward(pooled)?.reshape((b, 2 * c, 1, 1))?;
        let gamma = (film.narrow(1, 0, c)? + 1.0)?;
        let beta = film.narrow(1, c, c)?;
        let mut f = visual.broadcast_mul(&gamma)?.broadcast_add(&beta)?;
        if let Some(matcher) = &self.matcher {
            // [B, k, C] x [B, C, h w] -> [B, k, h, w], scaled as attention scores.
            let k = self.match_maps;
            let m = matcher.forward(pooled)?.reshape((b, k, c))?;
            let maps = (m.matmul(&visual.reshape((b, c, h * w))?)? / (c as f64).sqrt())?
                .reshape((b, k, h, w))?;
            f = Tensor::cat(&[&f, &maps], 1)?;
        }
        let x = self.conv1.forward(&f)?.gelu_erf()?;
        let x = x.upsample_nearest2d(h * self.upsample, w * self.upsample)?;
        let mut x = self.conv2.forward(&x)?.gelu_erf()?;
        if let Some(skip) = &self.pixel_skip {
            let (ho, wo) = (h * self.upsample, w * self.upsample);
            let pixels = pixels.ok_or_else(|| {
                crate::GroundingError::Unsupported(format!(
                    "this {head} head reads the input pixels, but the backbone gave none (it has no fixed input size)"
                ))
            })?;
            let (_, _, ih, iw) = pixels.dims4()?;
            if ih % ho != 0 || iw % wo != 0 {
                return Err(pvla_backbone::BackboneError::Shape {
                    what: format!("{head} pixel skip input"),
                    got: pixels.dims().to_vec(),
                    expected: format!("an image size that is a multiple of the {ho}x{wo} heatmap"),
                }
                .into());
            }
            let p = skip.stem.forward(pixels)?.gelu_erf()?;
            let p = p.avg_pool2d((ih / ho, iw / wo))?;
            let p = skip.conv.forward(&p)?.gelu_erf()?;
            let mut parts = vec![x, p];
            if let Some((matcher, n)) = &skip.matcher {
                // [B, n, k] x [B, k, ho wo] -> [B, n, ho, wo], as the patch maps.
                let k = parts[1].dim(1)?;
                let m = matcher.forward(pooled)?.reshape((b, *n, k))?;
                let maps = (m.matmul(&parts[1].reshape((b, k, ho * wo))?)? / (k as f64).sqrt())?
                    .reshape((b, *n, ho, wo))?;
                parts.push(maps);
            }
            x = skip.fuse.forward(&Tensor::cat(&parts, 1)?)?.gelu_erf()?;
        }
        Ok(self.out.forward(&x)?.squeeze(1)?)
    }
}

/// FiLM-modulated convolutional heatmap decoder of the OFG expert.
#[derive(Debug, Clone)]
pub struct OfgHead {
    decoder: HeatmapDecoder,
}

impl OfgHead {
    /// A head over F_vis with `channels` channels, modulated by g of width `dim`.
    pub fn new(cfg: &HeadsConfig, dim: usize, channels: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            decoder: HeatmapDecoder::new(
                DecoderSize {
                    query: dim,
                    visual: channels,
                    channels: cfg.ofg_channels,
                    upsample: cfg.ofg_upsample,
                    pixel_channels: cfg.ofg_pixel_channels,
                    match_maps: cfg.ofg_match_maps,
                    pixel_match_maps: cfg.ofg_pixel_match_maps,
                },
                vb,
            )?,
        })
    }

    /// F_vis [B, C, h, w], g_ofg [B, d] and, for a head with a pixel skip,
    /// the input images [B, 3, H, W] -> heatmap logits [B, s h, s w].
    pub fn forward(
        &self,
        visual: &Tensor,
        pooled: &Tensor,
        pixels: Option<&Tensor>,
    ) -> Result<Tensor> {
        self.decoder.forward(visual, pooled, pixels, "OFG")
    }
}

/// The heatmap peak (i*, j*) of `logits` [H_o, W_o] as (j*/(W_o-1), i*/(H_o-1)):
/// the geometry crate's peak and mapping (ties go to the first maximum in
/// row-major order). Logits must also be finite here: an infinite logit is a
/// broken head, not a confident one.
pub(crate) fn heatmap_peak(logits: &[f32], h: usize, w: usize) -> Result<[f32; 2]> {
    if let Some((index, &value)) = logits.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(pvla_backbone::BackboneError::NonFinite {
            what: "heatmap".into(),
            value,
            index,
        }
        .into());
    }
    let shape_error = |why: String| pvla_backbone::BackboneError::Shape {
        what: "heatmap".into(),
        got: vec![logits.len()],
        expected: format!("{h}x{w} values with both sides at least 2 ({why})"),
    };
    let side = |n: usize| u32::try_from(n).map_err(|e| shape_error(e.to_string()));
    let point = HeatmapPeak::find(logits, side(w)?, side(h)?)
        .and_then(|peak| peak.normalized())
        .map_err(|e| shape_error(e.to_string()))?;
    Ok([point.x() as f32, point.y() as f32])
}

/// Peaks of a batch of heatmaps [B, H_o, W_o].
pub fn heatmap_peaks(logits: &Tensor) -> Result<Vec<[f32; 2]>> {
    let (_, h, w) = logits.dims3()?;
    logits
        .to_vec3::<f32>()?
        .into_iter()
        .map(|m| heatmap_peak(&m.concat(), h, w))
        .collect()
}

/// Fixed sinusoidal encodings [T, d] of the waypoint index.
fn temporal_encoding(t: usize, d: usize, device: &Device) -> Result<Tensor> {
    let data: Vec<f32> = (0..t)
        .flat_map(|p| {
            (0..d).map(move |i| {
                let freq = 1.0 / 10000f64.powf((2 * (i / 2)) as f64 / d as f64);
                let a = p as f64 * freq;
                (if i % 2 == 0 { a.sin() } else { a.cos() }) as f32
            })
        })
        .collect();
    Ok(Tensor::from_vec(data, (t, d), device)?)
}

/// Learned temporal queries attending H_mm directly.
#[derive(Debug, Clone)]
pub struct VtgHead {
    queries: Tensor,
    temporal: Tensor,
    w_q: Linear,
    w_k: Linear,
    w_v: Linear,
    proj: Linear,
    heads: usize,
}

impl VtgHead {
    /// A head over H_mm of width `hidden`.
    pub fn new(cfg: &HeadsConfig, hidden: usize, vb: VarBuilder) -> Result<Self> {
        let d = cfg.vtg_dim;
        Ok(Self {
            queries: vb.get_with_hints(
                (cfg.waypoints, d),
                "queries",
                candle_nn::Init::Randn {
                    mean: 0.0,
                    stdev: 1.0,
                },
            )?,
            temporal: temporal_encoding(cfg.waypoints, d, vb.device())?,
            w_q: candle_nn::linear_no_bias(d, d, vb.pp("w_q"))?,
            w_k: candle_nn::linear_no_bias(hidden, d, vb.pp("w_k"))?,
            w_v: candle_nn::linear_no_bias(hidden, d, vb.pp("w_v"))?,
            proj: candle_nn::linear(d, 2, vb.pp("proj"))?,
            heads: cfg.vtg_heads,
        })
    }

    /// H_mm [B, N, D], key_mask [B, N] -> waypoints [B, T, 2] in [0, 1].
    pub fn forward(&self, hidden: &Tensor, key_mask: &Tensor) -> Result<Tensor> {
        let (b, n, _) = hidden.dims3()?;
        let (t, d) = self.queries.dims2()?;
        let (h, hd) = (self.heads, d / self.heads);
        let q = self.w_q.forward(&(&self.queries + &self.temporal)?)?;
        let q = q
            .reshape((1, t, h, hd))?
            .transpose(1, 2)?
            .broadcast_as((b, h, t, hd))?
            .contiguous()?;
        let split = |x: Tensor| -> Result<Tensor> {
            Ok(x.reshape((b, n, h, hd))?.transpose(1, 2)?.contiguous()?)
        };
        let k = split(self.w_k.forward(hidden)?)?;
        let v = split(self.w_v.forward(hidden)?)?;
        let scores = (q.matmul(&k.t()?)? / (hd as f64).sqrt())?
            .broadcast_add(&key_padding_mask(key_mask)?)?;
        let z = softmax(&scores)?
            .matmul(&v)?
            .transpose(1, 2)?
            .reshape((b, t, d))?;
        Ok(candle_nn::ops::sigmoid(&self.proj.forward(&z)?)?)
    }
}

/// Attention-readout scores over the visual tokens: query 0's scores [B, n_vis].
pub fn attention_visual_scores(scores: &Tensor, visual: std::ops::Range<usize>) -> Result<Tensor> {
    Ok(scores.i((.., 0, visual.start..visual.end))?.contiguous()?)
}

/// The attention readout: argmax over visual tokens -> that patch's centre, normalized.
///
/// Patch (r, c) of a (gh, gw) grid over a W x H image covers pixels
/// [c p, (c + 1) p); its centre u = c p + (p - 1) / 2 maps to x = u / (W - 1).
pub fn attention_readout(
    visual_scores: &Tensor,
    grid: (usize, usize),
    image: (u32, u32),
) -> Result<Vec<[f32; 2]>> {
    let (gh, gw) = grid;
    let idx = visual_scores
        .argmax(D::Minus1)?
        .to_dtype(DType::U32)?
        .to_vec1::<u32>()?;
    let (w, h) = (image.0 as f32, image.1 as f32);
    let (pw, ph) = (w / gw as f32, h / gh as f32);
    Ok(idx
        .into_iter()
        .map(|k| {
            let (r, c) = ((k as usize / gw) as f32, (k as usize % gw) as f32);
            [
                (c * pw + (pw - 1.0) / 2.0) / (w - 1.0),
                (r * ph + (ph - 1.0) / 2.0) / (h - 1.0),
            ]
        })
        .collect())
}

/// The visual-token index whose patch contains normalized point p (the attention head's target).
pub fn patch_index(p: [f32; 2], grid: (usize, usize)) -> usize {
    let (gh, gw) = grid;
    let c = ((p[0].clamp(0.0, 1.0) * gw as f32) as usize).min(gw - 1);
    let r = ((p[1].clamp(0.0, 1.0) * gh as f32) as usize).min(gh - 1);
    r * gw + c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heatmap_peak_uses_the_paper_mapping() {
        // 3 x 5 map, peak at row 2, column 1 -> (1/4, 2/2).
        let mut m = vec![0f32; 15];
        m[2 * 5 + 1] = 3.0;
        assert_eq!(heatmap_peak(&m, 3, 5).unwrap(), [0.25, 1.0]);
        m[7] = f32::NAN;
        assert!(
            heatmap_peak(&m, 3, 5)
                .unwrap_err()
                .to_string()
                .contains("NaN")
        );
    }

    #[test]
    fn soft_argmax_is_the_expected_cell() {
        let dev = Device::Cpu;
        // A 2x3 map with all mass on cell (1, 2) -> (1, 1); uniform -> the centre.
        let peaked = Tensor::from_vec(
            vec![
                -1e4f32, -1e4, -1e4, -1e4, -1e4, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
            ],
            (2, 2, 3),
            &dev,
        )
        .unwrap();
        let p = soft_argmax(&peaked).unwrap().to_vec2::<f32>().unwrap();
        assert!(
            (p[0][0] - 1.0).abs() < 1e-5 && (p[0][1] - 1.0).abs() < 1e-5,
            "{p:?}"
        );
        assert!(
            (p[1][0] - 0.5).abs() < 1e-6 && (p[1][1] - 0.5).abs() < 1e-6,
            "{p:?}"
        );
        let thin = Tensor::zeros((1, 1, 3), DType::F32, &dev).unwrap();
        assert!(soft_argmax(&thin).is_err());
    }

    #[test]
    fn the_pointing_pixel_path_decodes_a_heatmap_to_its_point() {
        let dev = Device::Cpu;
        let cfg = HeadsConfig {
            pointing_upsample: 2,
            pointing_channels: 8,
            pointing_pixel_channels: 4,
            ..HeadsConfig::default()
        };
        let map = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
        let head = PointingHead::new(&cfg, 8, 6, vb).unwrap();
        let names: Vec<String> = map.data().lock().unwrap().keys().cloned().collect();
        assert!(
            names.iter().any(|k| k == "heatmap.pixel_stem.weight"),
            "{names:?}"
        );
        assert!(!names.iter().any(|k| k.starts_with("proj.")), "{names:?}");
        let grounded = Tensor::randn(0f32, 1.0, (2, 5, 8), &dev).unwrap();
        let visual = Tensor::randn(0f32, 1.0, (2, 6, 3, 4), &dev).unwrap();
        let pixels = Tensor::rand(0f32, 1.0, (2, 3, 12, 16), &dev).unwrap();
        let out = head.forward(&grounded, &visual, Some(&pixels)).unwrap();
        let heatmap = out.heatmap.unwrap();
        assert_eq!(heatmap.dims(), [2, 6, 8]);
        let points = out.points.to_vec2::<f32>().unwrap();
        let expected = soft_argmax(&heatmap).unwrap().to_vec2::<f32>().unwrap();
        assert_eq!(points, expected);
        assert!(points.iter().flatten().all(|v| (0.0..=1.0).contains(v)));
        let e = head
            .forward(&grounded, &visual, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("Pointing head reads the input pixels"), "{e}");
        // The paper's head has `proj` and no heatmap.
        let map = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
        let paper = PointingHead::new(&HeadsConfig::default(), 8, 6, vb).unwrap();
        assert!(map.data().lock().unwrap().contains_key("proj.weight"));
        assert!(
            paper
                .forward(&grounded, &visual, None)
                .unwrap()
                .heatmap
                .is_none()
        );
    }

    #[test]
    fn the_ofg_pixel_skip_reads_the_image_at_heatmap_resolution() {
        let dev = Device::Cpu;
        let cfg = HeadsConfig {
            ofg_upsample: 2,
            ofg_pixel_channels: 4,
            ..HeadsConfig::default()
        };
        let map = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
        let head = OfgHead::new(&cfg, 8, 6, vb).unwrap();
        let names: Vec<String> = map.data().lock().unwrap().keys().cloned().collect();
        for n in ["pixel_stem.weight", "pixel_conv.weight", "fuse.weight"] {
            assert!(names.iter().any(|k| k == n), "{n} in {names:?}");
        }
        // The logit layer starts at zero; move it so the output depends on the input.
        for (k, v) in map.data().lock().unwrap().iter() {
            if k.starts_with("out.") {
                v.set(&v.ones_like().unwrap()).unwrap();
            }
        }
        let visual = Tensor::zeros((1, 6, 3, 4), DType::F32, &dev).unwrap();
        let pooled = Tensor::zeros((1, 8), DType::F32, &dev).unwrap();
        // 12 x 16 image, heatmap 6 x 8: a 2x2 pooling of the stem.
        let dark = Tensor::zeros((1, 3, 12, 16), DType::F32, &dev).unwrap();
        let bright = Tensor::ones((1, 3, 12, 16), DType::F32, &dev).unwrap();
        let a = head.forward(&visual, &pooled, Some(&dark)).unwrap();
        let b = head.forward(&visual, &pooled, Some(&bright)).unwrap();
        assert_eq!(a.dims(), [1, 6, 8]);
        let diff = (a - b).unwrap().abs().unwrap().sum_all().unwrap();
        assert!(
            diff.to_scalar::<f32>().unwrap() > 1e-4,
            "the pixels change the heatmap"
        );
        let e = head
            .forward(&visual, &pooled, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("pixels"), "{e}");
        let odd = Tensor::zeros((1, 3, 13, 16), DType::F32, &dev).unwrap();
        let e = head
            .forward(&visual, &pooled, Some(&odd))
            .unwrap_err()
            .to_string();
        assert!(e.contains("6x8"), "{e}");
    }

    #[test]
    fn match_maps_let_the_query_choose_the_location() {
        // Two patches carry different features; FiLM is held at identity, so
        // only the match maps tell the decoder which query asks for which.
        let dev = Device::Cpu;
        let cfg = HeadsConfig {
            ofg_upsample: 1,
            ofg_channels: 8,
            ofg_match_maps: 2,
            ..HeadsConfig::default()
        };
        let map = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
        let head = OfgHead::new(&cfg, 4, 6, vb).unwrap();
        {
            let data = map.data().lock().unwrap();
            assert_eq!(data["match.weight"].dims(), [12, 4]);
            assert_eq!(data["conv1.weight"].dims(), [8, 8, 3, 3]);
        }
        let mut f = vec![0f32; 2 * 6 * 12];
        for b in 0..2 {
            f[b * 72] = 1.0; // channel 0 at patch (0, 0)
            f[b * 72 + 12 + 11] = 1.0; // channel 1 at patch (2, 3)
        }
        let visual = Tensor::from_vec(f, (2, 6, 3, 4), &dev).unwrap();
        let queries = Tensor::new(&[[1f32, 0., 0., 0.], [0., 1., 0., 0.]], &dev).unwrap();
        // Query 0 asks for patch (0, 0) = cell 0, query 1 for patch (2, 3) = cell 11.
        let logits = fit_with_film_held(&map, &head, &visual, &queries, None, [0, 11]);
        let peaks = heatmap_peaks(&logits).unwrap();
        assert_eq!(peaks, vec![[0.0, 0.0], [1.0, 1.0]], "{logits}");
    }

    /// Trains every tensor of `map` but FiLM's, which is held at identity
    /// (zero), for 200 steps of a softmax over the heatmap's cells towards
    /// cell `targets[b]` for query `b` of two; the logits after.
    fn fit_with_film_held(
        map: &candle_nn::VarMap,
        head: &OfgHead,
        visual: &Tensor,
        queries: &Tensor,
        pixels: Option<&Tensor>,
        targets: [u32; 2],
    ) -> Tensor {
        let trained: Vec<candle_core::Var> = {
            let data = map.data().lock().unwrap();
            for (k, v) in data.iter() {
                if k.starts_with("film.") {
                    v.set(&v.zeros_like().unwrap()).unwrap();
                }
            }
            data.iter()
                .filter(|(k, _)| !k.starts_with("film."))
                .map(|(_, v)| v.clone())
                .collect()
        };
        let target = Tensor::new(&targets, visual.device()).unwrap();
        let mut opt = candle_nn::AdamW::new(
            trained,
            candle_nn::ParamsAdamW {
                lr: 0.05,
                ..Default::default()
            },
        )
        .unwrap();
        use candle_nn::Optimizer;
        for _ in 0..200 {
            let logits = head.forward(visual, queries, pixels).unwrap();
            let cells = logits.dim(1).unwrap() * logits.dim(2).unwrap();
            let logp =
                candle_nn::ops::log_softmax(&logits.reshape((2, cells)).unwrap(), 1).unwrap();
            let loss = candle_nn::loss::nll(&logp, &target).unwrap();
            opt.backward_step(&loss).unwrap();
        }
        head.forward(visual, queries, pixels).unwrap()
    }

    #[test]
    fn pixel_match_maps_let_the_query_choose_inside_a_patch() {
        // One patch, its feature the same for both queries, FiLM held at
        // identity: only the pixel match maps can tell which of the two
        // coloured blobs inside the patch a query asks for.
        let dev = Device::Cpu;
        let cfg = HeadsConfig {
            ofg_upsample: 2,
            ofg_channels: 8,
            ofg_pixel_channels: 4,
            ofg_pixel_match_maps: 2,
            ..HeadsConfig::default()
        };
        let map = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&map, DType::F32, &dev);
        let head = OfgHead::new(&cfg, 4, 6, vb).unwrap();
        {
            let data = map.data().lock().unwrap();
            assert_eq!(data["pixel_match.weight"].dims(), [8, 4]);
            assert_eq!(data["fuse.weight"].dims(), [8, 8 + 4 + 2, 3, 3]);
        }
        let visual = Tensor::ones((2, 6, 1, 1), DType::F32, &dev).unwrap();
        // A 4 x 4 image: red in its top-left 2 x 2 cell, blue bottom-right.
        let mut px = vec![0f32; 2 * 3 * 16];
        for b in 0..2 {
            for (row, col) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                px[b * 48 + row * 4 + col] = 1.0;
                px[b * 48 + 2 * 16 + (row + 2) * 4 + col + 2] = 1.0;
            }
        }
        let pixels = Tensor::from_vec(px, (2, 3, 4, 4), &dev).unwrap();
        let queries = Tensor::new(&[[1f32, 0., 0., 0.], [0., 1., 0., 0.]], &dev).unwrap();
        // Query 0 asks for the red cell 0, query 1 for the blue cell 3.
        let logits = fit_with_film_held(&map, &head, &visual, &queries, Some(&pixels), [0, 3]);
        let peaks = heatmap_peaks(&logits).unwrap();
        assert_eq!(peaks, vec![[0.0, 0.0], [1.0, 1.0]], "{logits}");
        let without_skip = HeadsConfig {
            ofg_pixel_channels: 0,
            ..cfg
        };
        let e = without_skip.validate().unwrap_err().to_string();
        assert!(e.contains("ofg_pixel_match_maps"), "{e}");
    }

    #[test]
    fn attention_readout_maps_patch_centres() {
        // Grid 2 x 4 over a 32 x 16 image (8 px patches); token 6 = row 1, col 2.
        let mut s = vec![0f32; 8];
        s[6] = 1.0;
        let t = Tensor::from_vec(s, (1, 8), &Device::Cpu).unwrap();
        let p = attention_readout(&t, (2, 4), (32, 16)).unwrap()[0];
        assert!(
            (p[0] - 19.5 / 31.0).abs() < 1e-6 && (p[1] - 11.5 / 15.0).abs() < 1e-6,
            "{p:?}"
        );
        assert_eq!(patch_index(p, (2, 4)), 6);
    }
}
