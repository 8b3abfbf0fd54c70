//! Candidate 1: candle (candle-core + candle-nn, CPU). One MoLoRA adaptation step of the expression adapter:
//! style encoder + identity encoder over the reference track, cond + decoder + head over frozen audio-path
//! activations, L1 loss, backward, Adam. Random weights (timing only). `--gradcheck`: f64 tiny case vs
//! central finite differences.

use adapt_bench::{
    clamp_rank, report_gradcheck, report_timing, time_steps, Opts, Rng, Shape, ALPHA, LR, RANKS,
};
use candle_core::{DType, Device, Result, Tensor, Var, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW};

struct Ctx<'a> {
    rng: Rng,
    dt: DType,
    dev: &'a Device,
    vars: Vec<Var>,
    rand_b: bool,
}

impl Ctx<'_> {
    fn tensor(&mut self, shape: &[usize], a: f64) -> Result<Tensor> {
        let n = shape.iter().product();
        Tensor::from_vec(self.rng.uniform(n, a), shape, self.dev)?.to_dtype(self.dt)
    }
}

/// A linear map (or a conv as a linear map of its sliding windows) with MoLoRA branches on its weight.
struct Lora {
    w0: Tensor,
    bias: Option<Tensor>,
    a: Vec<Var>,
    b: Vec<Var>,
    gate: Var,
    scale: Vec<f64>,
}

impl Lora {
    fn new(cx: &mut Ctx, m: usize, n: usize, bias: bool) -> Result<Self> {
        let bound = 1.0 / (n as f64).sqrt();
        let w0 = cx.tensor(&[m, n], bound)?;
        let bias = if bias {
            Some(cx.tensor(&[m], bound)?)
        } else {
            None
        };
        let (mut a, mut b, mut scale) = (vec![], vec![], vec![]);
        for r in RANKS {
            let r = clamp_rank(r, m, n);
            let av = Var::from_tensor(&cx.tensor(&[r, n], bound)?)?;
            let bv = if cx.rand_b {
                Var::from_tensor(&cx.tensor(&[m, r], 0.1)?)?
            } else {
                Var::zeros((m, r), cx.dt, cx.dev)?
            };
            cx.vars.push(av.clone());
            cx.vars.push(bv.clone());
            a.push(av);
            b.push(bv);
            scale.push(ALPHA / r as f64);
        }
        let gate = Var::ones(RANKS.len(), cx.dt, cx.dev)?;
        cx.vars.push(gate.clone());
        Ok(Lora {
            w0,
            bias,
            a,
            b,
            gate,
            scale,
        })
    }

    /// W0 + sum_i g_i (alpha / r_i) B_i A_i, [m, n].
    fn weight(&self) -> Result<Tensor> {
        let mut w = self.w0.clone();
        for i in 0..self.a.len() {
            let d = self.b[i].as_tensor().matmul(self.a[i].as_tensor())?;
            let g = self
                .gate
                .as_tensor()
                .narrow(0, i, 1)?
                .affine(self.scale[i], 0.0)?;
            w = (w + d.broadcast_mul(&g)?)?;
        }
        Ok(w)
    }

    /// x [.., n] -> [.., m].
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let w = self.weight()?;
        let dims = x.dims().to_vec();
        let n = dims[dims.len() - 1];
        let rows: usize = dims[..dims.len() - 1].iter().product();
        let y = x.reshape((rows, n))?.matmul(&w.t()?)?;
        let y = match &self.bias {
            Some(b) => y.broadcast_add(b)?,
            None => y,
        };
        let mut out = dims;
        let last = out.len() - 1;
        out[last] = w.dim(0)?;
        y.reshape(out)
    }
}

/// Sliding windows of x [B, T, C] over time with zero padding: [B, T, C, k].
fn windows(x: &Tensor, k: usize, left: usize, right: usize) -> Result<Tensor> {
    let t = x.dim(1)?;
    let p = x.pad_with_zeros(1, left, right)?;
    let shifts = (0..k)
        .map(|j| p.narrow(1, j, t))
        .collect::<Result<Vec<_>>>()?;
    Tensor::stack(&shifts, 3)
}

struct Norm {
    g: Tensor,
    b: Tensor,
}

impl Norm {
    fn new(cx: &mut Ctx, d: usize) -> Result<Self> {
        let g = (cx.tensor(&[d], 0.1)? + 1.0)?;
        let b = cx.tensor(&[d], 0.1)?;
        Ok(Norm { g, b })
    }
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        normalize(x)?.broadcast_mul(&self.g)?.broadcast_add(&self.b)
    }
}

/// LayerNorm without affine (composed ops: candle-nn's fused layer_norm has no backward).
fn normalize(x: &Tensor) -> Result<Tensor> {
    let d = x.dim(D::Minus1)? as f64;
    let xc = x.broadcast_sub(&(x.sum_keepdim(D::Minus1)? / d)?)?;
    let var = (xc.sqr()?.sum_keepdim(D::Minus1)? / d)?;
    xc.broadcast_div(&(var + 1e-5)?.sqrt()?)
}

struct FeedForward {
    norm: Norm,
    l1: Lora,
    l2: Lora,
}

impl FeedForward {
    fn new(cx: &mut Ctx, s: &Shape) -> Result<Self> {
        let d = s.width;
        Ok(FeedForward {
            norm: Norm::new(cx, d)?,
            l1: Lora::new(cx, s.ff_mult * d, d, true)?,
            l2: Lora::new(cx, d, s.ff_mult * d, true)?,
        })
    }
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        self.l2.fwd(&self.l1.fwd(&self.norm.fwd(x)?)?.silu()?)
    }
}

struct Attention {
    norm: Norm,
    qkv: Lora,
    proj: Lora,
    heads: usize,
    /// Relative position bias + band mask [1, h, T, T] (frozen), None: full attention.
    bias: Option<Tensor>,
}

impl Attention {
    fn new(cx: &mut Ctx, s: &Shape, band: Option<(usize, usize)>) -> Result<Self> {
        let d = s.width;
        let h = s.heads;
        let norm = Norm::new(cx, d)?;
        let qkv = Lora::new(cx, 3 * d, d, true)?;
        let proj = Lora::new(cx, d, d, true)?;
        let bias = match band {
            None => None,
            Some((band, t)) => {
                let rel = cx.rng.uniform(h * (band + 1), 0.5);
                let mut v = vec![0f64; h * t * t];
                for hh in 0..h {
                    for q in 0..t {
                        for k in 0..t {
                            let ok = q >= k && q - k <= band;
                            v[(hh * t + q) * t + k] = if ok {
                                rel[hh * (band + 1) + (q - k)]
                            } else {
                                -1e9
                            };
                        }
                    }
                }
                Some(Tensor::from_vec(v, (1, h, t, t), cx.dev)?.to_dtype(cx.dt)?)
            }
        };
        Ok(Attention {
            norm,
            qkv,
            proj,
            heads: h,
            bias,
        })
    }

    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let (b, t, d) = x.dims3()?;
        let (h, dh) = (self.heads, d / self.heads);
        let qkv = self.qkv.fwd(&self.norm.fwd(x)?)?;
        let split = |i: usize| {
            qkv.narrow(2, i * d, d)?
                .reshape((b, t, h, dh))?
                .transpose(1, 2)?
                .contiguous()
        };
        let (q, k, v) = (split(0)?, split(1)?, split(2)?);
        let mut att = (q.matmul(&k.t()?)? / (dh as f64).sqrt())?;
        if let Some(bias) = &self.bias {
            att = att.broadcast_add(bias)?;
        }
        let att = candle_nn::ops::softmax(&att, D::Minus1)?;
        let y = att.matmul(&v)?.transpose(1, 2)?.reshape((b, t, d))?;
        self.proj.fwd(&y)
    }
}

struct ConvModule {
    norm: Norm,
    pw1: Lora,
    dw: Lora,
    norm2: Norm,
    pw2: Lora,
    k: usize,
    causal: bool,
}

impl ConvModule {
    fn new(cx: &mut Ctx, s: &Shape, causal: bool) -> Result<Self> {
        let d = s.width;
        Ok(ConvModule {
            norm: Norm::new(cx, d)?,
            pw1: Lora::new(cx, 2 * d, d, true)?,
            dw: Lora::new(cx, d, s.kernel, true)?,
            norm2: Norm::new(cx, d)?,
            pw2: Lora::new(cx, d, d, true)?,
            k: s.kernel,
            causal,
        })
    }

    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let d = x.dim(2)?;
        let y = self.pw1.fwd(&self.norm.fwd(x)?)?;
        let y = (y.narrow(2, 0, d)? * candle_nn::ops::sigmoid(&y.narrow(2, d, d)?)?)?;
        let (l, r) = if self.causal {
            (self.k - 1, 0)
        } else {
            ((self.k - 1) / 2, self.k / 2)
        };
        // depthwise conv: weight [d, k] applied to each channel's window
        let w = self.dw.weight()?;
        let mut y = windows(&y, self.k, l, r)?.broadcast_mul(&w)?.sum(3)?;
        if let Some(b) = &self.dw.bias {
            y = y.broadcast_add(b)?;
        }
        self.pw2.fwd(&self.norm2.fwd(&y)?.silu()?)
    }
}

struct Conformer {
    ff1: FeedForward,
    att: Attention,
    conv: ConvModule,
    ff2: FeedForward,
    norm: Norm,
}

impl Conformer {
    fn new(cx: &mut Ctx, s: &Shape, band: Option<(usize, usize)>, causal: bool) -> Result<Self> {
        Ok(Conformer {
            ff1: FeedForward::new(cx, s)?,
            att: Attention::new(cx, s, band)?,
            conv: ConvModule::new(cx, s, causal)?,
            ff2: FeedForward::new(cx, s)?,
            norm: Norm::new(cx, s.width)?,
        })
    }
    fn fwd(&self, x: &Tensor) -> Result<Tensor> {
        let x = (x + (self.ff1.fwd(x)? * 0.5)?)?;
        let x = (&x + self.att.fwd(&x)?)?;
        let x = (&x + self.conv.fwd(&x)?)?;
        let x = (&x + (self.ff2.fwd(&x)? * 0.5)?)?;
        self.norm.fwd(&x)
    }
}

/// Conditional LayerNorm: normalize(x) * g(c) + b(c).
struct CondNorm {
    g: Lora,
    b: Lora,
}

impl CondNorm {
    fn fwd(&self, x: &Tensor, c: &Tensor) -> Result<Tensor> {
        normalize(x)?
            .broadcast_mul(&self.g.fwd(c)?.unsqueeze(1)?)?
            .broadcast_add(&self.b.fwd(c)?.unsqueeze(1)?)
    }
}

struct Model {
    s: Shape,
    // identity encoder
    c1: Lora,
    n1: CondNorm,
    c2: Lora,
    n2: CondNorm,
    id_out: Lora,
    // style encoder
    inp: Lora,
    style: Vec<Conformer>,
    style_out: Lora,
    // decoder
    cond: Lora,
    decoder: Vec<Conformer>,
    head: Lora,
}

impl Model {
    fn new(cx: &mut Ctx, s: Shape) -> Result<Self> {
        let (d, k, o) = (s.width, s.kernel, s.n_out);
        let band = Some((s.band, s.crop));
        Ok(Model {
            s,
            c1: Lora::new(cx, d, o * k, true)?,
            n1: CondNorm {
                g: Lora::new(cx, d, o, true)?,
                b: Lora::new(cx, d, o, true)?,
            },
            c2: Lora::new(cx, d, d * k, true)?,
            n2: CondNorm {
                g: Lora::new(cx, d, o, true)?,
                b: Lora::new(cx, d, o, true)?,
            },
            id_out: Lora::new(cx, s.emb, d, true)?,
            inp: Lora::new(cx, d, o, true)?,
            style: (0..s.style_layers)
                .map(|_| Conformer::new(cx, &s, None, false))
                .collect::<Result<_>>()?,
            style_out: Lora::new(cx, s.emb, d, true)?,
            cond: Lora::new(cx, d, 2 * s.emb, true)?,
            decoder: (0..s.decoder_layers)
                .map(|_| Conformer::new(cx, &s, band, true))
                .collect::<Result<_>>()?,
            head: Lora::new(cx, o, d, true)?,
        })
    }

    /// reference [1, R, 52], audio activations [B, T, d], target [B, T, 52] -> L1 loss.
    fn loss(&self, reference: &Tensor, audio: &Tensor, target: &Tensor) -> Result<Tensor> {
        let k = self.s.kernel;
        let (l, r) = (k / 2, k / 2);
        // identity encoder
        let c = reference.mean(1)?;
        let x = self
            .c1
            .fwd(&windows(reference, k, l, r)?.flatten_from(2)?)?;
        let x = self.n1.fwd(&x, &c)?.relu()?;
        let x = self.c2.fwd(&windows(&x, k, l, r)?.flatten_from(2)?)?;
        let x = self.n2.fwd(&x, &c)?.relu()?;
        let identity = self.id_out.fwd(&x.mean(1)?)?;
        // style encoder
        let mut x = self.inp.fwd(reference)?;
        for layer in &self.style {
            x = layer.fwd(&x)?;
        }
        let style = self.style_out.fwd(&x.mean(1)?)?;
        // decoder
        let cond = self.cond.fwd(&Tensor::cat(&[&identity, &style], 1)?)?;
        let mut x = audio.broadcast_add(&cond.unsqueeze(1)?)?;
        for layer in &self.decoder {
            x = layer.fwd(&x)?;
        }
        let pred = candle_nn::ops::sigmoid(&self.head.fwd(&x)?)?;
        (pred - target)?.abs()?.mean_all()
    }
}

struct Batch {
    reference: Tensor,
    audio: Tensor,
    target: Tensor,
}

fn setup(s: Shape, dt: DType, dev: &Device, rand_b: bool) -> Result<(Model, Vec<Var>, Batch)> {
    let mut cx = Ctx {
        rng: Rng::new(0),
        dt,
        dev,
        vars: vec![],
        rand_b,
    };
    let model = Model::new(&mut cx, s)?;
    let reference = (cx.tensor(&[1, s.ref_frames, s.n_out], 0.5)? + 0.5)?;
    let audio = cx.tensor(&[s.batch, s.crop, s.width], 1.5)?;
    let target = (cx.tensor(&[s.batch, s.crop, s.n_out], 0.5)? + 0.5)?;
    Ok((
        model,
        cx.vars,
        Batch {
            reference,
            audio,
            target,
        },
    ))
}

fn gradcheck() -> Result<()> {
    let dev = Device::Cpu;
    let (model, vars, x) = setup(Shape::tiny(), DType::F64, &dev, true)?;
    let loss_of = |m: &Model| -> Result<f64> {
        m.loss(&x.reference, &x.audio, &x.target)?
            .to_scalar::<f64>()
    };
    let grads = model.loss(&x.reference, &x.audio, &x.target)?.backward()?;
    let mut rng = Rng::new(7);
    let (mut checked, mut max_abs, mut max_rel) = (0, 0f64, 0f64);
    let eps = 1e-6;
    for (vi, var) in vars.iter().enumerate() {
        if vi % 3 != 0 {
            continue;
        }
        let g = grads
            .get(var.as_tensor())
            .map(|g| g.flatten_all()?.to_vec1::<f64>())
            .transpose()?;
        let orig = var.as_tensor().flatten_all()?.to_vec1::<f64>()?;
        let j = (rng.next_u64() % orig.len() as u64) as usize;
        let mut fd = [0f64; 2];
        for (si, sign) in [1.0, -1.0].iter().enumerate() {
            let mut p = orig.clone();
            p[j] += sign * eps;
            var.set(&Tensor::from_vec(p, var.shape(), &dev)?)?;
            fd[si] = loss_of(&model)?;
        }
        var.set(&Tensor::from_vec(orig, var.shape(), &dev)?)?;
        let num = (fd[0] - fd[1]) / (2.0 * eps);
        let ana = g.map_or(0.0, |g| g[j]);
        let abs = (num - ana).abs();
        max_abs = max_abs.max(abs);
        max_rel = max_rel.max(abs / num.abs().max(ana.abs()).max(1e-6));
        checked += 1;
    }
    report_gradcheck("candle", checked, max_abs, max_rel);
    Ok(())
}

fn main() -> Result<()> {
    let opts = Opts::parse();
    if opts.gradcheck {
        return gradcheck();
    }
    let dev = Device::Cpu;
    let (model, vars, x) = setup(Shape::full(), DType::F32, &dev, false)?;
    let trainable = vars.iter().map(|v| v.elem_count()).sum();
    let mut opt = AdamW::new(
        vars,
        ParamsAdamW {
            lr: LR,
            weight_decay: 0.0,
            ..Default::default()
        },
    )?;
    let mut losses = vec![];
    let ms = time_steps(opts.warmup, opts.steps, || -> Result<()> {
        let loss = model.loss(&x.reference, &x.audio, &x.target)?;
        opt.backward_step(&loss)?;
        losses.push(loss.to_scalar::<f32>()? as f64);
        Ok(())
    })?;
    report_timing(
        "candle",
        &ms,
        trainable,
        losses[0],
        losses[losses.len() - 1],
    );
    Ok(())
}
