//! Candidate 2: burn 0.22 (burn-tensor on the burn-ndarray backend, burn-autodiff). The same MoLoRA adaptation
//! step as bench-candle (see there). burn has no optimizer outside its Module system (burn-optim), so Adam is
//! written here over the parameter list (the same update as torch.optim.Adam). Random weights (timing only).
//! `--gradcheck`: f64 tiny case vs central finite differences.

use adapt_bench::{
    clamp_rank, report_gradcheck, report_timing, time_steps, Opts, Rng, Shape, ALPHA, LR, RANKS,
};
use burn_tensor::activation::{relu, softmax};
use burn_tensor::{DType, Device, Gradients, Tensor, TensorData};
use std::sync::atomic::{AtomicBool, Ordering};

/// burn-ndarray's sigmoid (and silu, built on it) rounds f64 tensors to f32 precision (`precision_probe`:
/// ~1e-8 error), which swamps central differences. The gradient check therefore composes them from exact ops
/// (1 / (1 + exp(-x))); the timed run uses burn's own activations.
static COMPOSED_ACTIVATIONS: AtomicBool = AtomicBool::new(false);

fn sigmoid<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if COMPOSED_ACTIVATIONS.load(Ordering::Relaxed) {
        x.neg().exp().add_scalar(1.0).recip()
    } else {
        burn_tensor::activation::sigmoid(x)
    }
}

fn silu<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if COMPOSED_ACTIVATIONS.load(Ordering::Relaxed) {
        x.clone() * sigmoid(x)
    } else {
        burn_tensor::activation::silu(x)
    }
}

/// The trainable parameters (all stored as rank-2 tensors; gates as [1, 4]).
struct Params {
    p: Vec<Tensor<2>>,
}

struct Ctx {
    rng: Rng,
    dt: DType,
    dev: Device,
    params: Params,
    rand_b: bool,
}

impl Ctx {
    fn data<const D: usize>(&mut self, shape: [usize; D], a: f64) -> Tensor<D> {
        let n = shape.iter().product();
        let v = self.rng.uniform(n, a);
        make(v, shape, &self.dev, self.dt)
    }
    fn push(&mut self, t: Tensor<2>) -> usize {
        self.params.p.push(t.require_grad());
        self.params.p.len() - 1
    }
}

fn make<const D: usize>(v: Vec<f64>, shape: [usize; D], dev: &Device, dt: DType) -> Tensor<D> {
    Tensor::<D>::from_data(TensorData::new(v, shape), (dev, dt))
}

struct Lora {
    w0: Tensor<2>,
    bias: Option<Tensor<1>>,
    a: Vec<usize>,
    b: Vec<usize>,
    gate: usize,
    scale: Vec<f64>,
}

impl Lora {
    fn new(cx: &mut Ctx, m: usize, n: usize) -> Self {
        let bound = 1.0 / (n as f64).sqrt();
        let w0 = cx.data([m, n], bound);
        let bias = Some(cx.data([m], bound));
        let (mut a, mut b, mut scale) = (vec![], vec![], vec![]);
        for r in RANKS {
            let r = clamp_rank(r, m, n);
            let at = cx.data([r, n], bound);
            a.push(cx.push(at));
            let bt = if cx.rand_b {
                cx.data([m, r], 0.1)
            } else {
                make(vec![0.0; m * r], [m, r], &cx.dev, cx.dt)
            };
            b.push(cx.push(bt));
            scale.push(ALPHA / r as f64);
        }
        let g = make(vec![1.0; RANKS.len()], [1, RANKS.len()], &cx.dev, cx.dt);
        let gate = cx.push(g);
        Lora {
            w0,
            bias,
            a,
            b,
            gate,
            scale,
        }
    }

    fn weight(&self, p: &Params) -> Tensor<2> {
        let mut w = self.w0.clone();
        for i in 0..self.a.len() {
            let d = p.p[self.b[i]].clone().matmul(p.p[self.a[i]].clone());
            let g = p.p[self.gate]
                .clone()
                .narrow(1, i, 1)
                .mul_scalar(self.scale[i]);
            w = w + d * g;
        }
        w
    }

    fn fwd<const D: usize>(&self, p: &Params, x: Tensor<D>) -> Tensor<D> {
        let w = self.weight(p);
        let dims = x.dims();
        let n = dims[D - 1];
        let rows: usize = dims[..D - 1].iter().product();
        let mut y = x.reshape([rows, n]).matmul(w.clone().transpose());
        if let Some(b) = &self.bias {
            y = y + b.clone().unsqueeze::<2>();
        }
        let mut out = dims;
        out[D - 1] = w.dims()[0];
        y.reshape(out)
    }
}

/// Sliding windows of x [B, T, C] over time with zero padding: [B, T, C, k].
fn windows(x: Tensor<3>, k: usize, left: usize, right: usize) -> Tensor<4> {
    let [b, t, c] = x.dims();
    let opt = (&x.device(), x.dtype());
    let mut parts = vec![];
    if left > 0 {
        parts.push(Tensor::<3>::zeros([b, left, c], opt.clone()));
    }
    parts.push(x.clone());
    if right > 0 {
        parts.push(Tensor::<3>::zeros([b, right, c], opt));
    }
    let p = Tensor::cat(parts, 1);
    Tensor::stack::<4>((0..k).map(|j| p.clone().narrow(1, j, t)).collect(), 3)
}

fn normalize(x: Tensor<3>) -> Tensor<3> {
    let mean = x.clone().mean_dim(2);
    let xc = x - mean;
    let var = xc.clone().square().mean_dim(2);
    xc / var.add_scalar(1e-5).sqrt()
}

struct Norm {
    g: Tensor<3>,
    b: Tensor<3>,
}

impl Norm {
    fn new(cx: &mut Ctx, d: usize) -> Self {
        Norm {
            g: cx.data([1, 1, d], 0.1).add_scalar(1.0),
            b: cx.data([1, 1, d], 0.1),
        }
    }
    fn fwd(&self, x: Tensor<3>) -> Tensor<3> {
        normalize(x) * self.g.clone() + self.b.clone()
    }
}

struct FeedForward {
    norm: Norm,
    l1: Lora,
    l2: Lora,
}

impl FeedForward {
    fn new(cx: &mut Ctx, s: &Shape) -> Self {
        let d = s.width;
        FeedForward {
            norm: Norm::new(cx, d),
            l1: Lora::new(cx, s.ff_mult * d, d),
            l2: Lora::new(cx, d, s.ff_mult * d),
        }
    }
    fn fwd(&self, p: &Params, x: Tensor<3>) -> Tensor<3> {
        self.l2.fwd(p, silu(self.l1.fwd(p, self.norm.fwd(x))))
    }
}

struct Attention {
    norm: Norm,
    qkv: Lora,
    proj: Lora,
    heads: usize,
    bias: Option<Tensor<4>>,
}

impl Attention {
    fn new(cx: &mut Ctx, s: &Shape, band: Option<(usize, usize)>) -> Self {
        let (d, h) = (s.width, s.heads);
        let norm = Norm::new(cx, d);
        let qkv = Lora::new(cx, 3 * d, d);
        let proj = Lora::new(cx, d, d);
        let bias = band.map(|(band, t)| {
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
            make(v, [1, h, t, t], &cx.dev, cx.dt)
        });
        Attention {
            norm,
            qkv,
            proj,
            heads: h,
            bias,
        }
    }

    fn fwd(&self, p: &Params, x: Tensor<3>) -> Tensor<3> {
        let [b, t, d] = x.dims();
        let (h, dh) = (self.heads, d / self.heads);
        let qkv = self.qkv.fwd(p, self.norm.fwd(x));
        let split = |i: usize| {
            qkv.clone()
                .narrow(2, i * d, d)
                .reshape([b, t, h, dh])
                .swap_dims(1, 2)
        };
        let (q, k, v) = (split(0), split(1), split(2));
        let mut att = q.matmul(k.transpose()).div_scalar((dh as f64).sqrt());
        if let Some(bias) = &self.bias {
            att = att + bias.clone();
        }
        let y = softmax(att, 3).matmul(v).swap_dims(1, 2).reshape([b, t, d]);
        self.proj.fwd(p, y)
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
    fn new(cx: &mut Ctx, s: &Shape, causal: bool) -> Self {
        let d = s.width;
        ConvModule {
            norm: Norm::new(cx, d),
            pw1: Lora::new(cx, 2 * d, d),
            dw: Lora::new(cx, d, s.kernel),
            norm2: Norm::new(cx, d),
            pw2: Lora::new(cx, d, d),
            k: s.kernel,
            causal,
        }
    }
    fn fwd(&self, p: &Params, x: Tensor<3>) -> Tensor<3> {
        let [b, t, d] = x.dims();
        let y = self.pw1.fwd(p, self.norm.fwd(x));
        let y = y.clone().narrow(2, 0, d) * sigmoid(y.narrow(2, d, d));
        let (l, r) = if self.causal {
            (self.k - 1, 0)
        } else {
            ((self.k - 1) / 2, self.k / 2)
        };
        let w = self.dw.weight(p).unsqueeze::<4>();
        let mut y = (windows(y, self.k, l, r) * w).sum_dim(3).reshape([b, t, d]);
        if let Some(bias) = &self.dw.bias {
            y = y + bias.clone().unsqueeze::<3>();
        }
        self.pw2.fwd(p, silu(self.norm2.fwd(y)))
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
    fn new(cx: &mut Ctx, s: &Shape, band: Option<(usize, usize)>, causal: bool) -> Self {
        Conformer {
            ff1: FeedForward::new(cx, s),
            att: Attention::new(cx, s, band),
            conv: ConvModule::new(cx, s, causal),
            ff2: FeedForward::new(cx, s),
            norm: Norm::new(cx, s.width),
        }
    }
    fn fwd(&self, p: &Params, x: Tensor<3>) -> Tensor<3> {
        let x = x.clone() + self.ff1.fwd(p, x).mul_scalar(0.5);
        let x = x.clone() + self.att.fwd(p, x);
        let x = x.clone() + self.conv.fwd(p, x);
        let x = x.clone() + self.ff2.fwd(p, x).mul_scalar(0.5);
        self.norm.fwd(x)
    }
}

struct CondNorm {
    g: Lora,
    b: Lora,
}

impl CondNorm {
    fn fwd(&self, p: &Params, x: Tensor<3>, c: Tensor<2>) -> Tensor<3> {
        normalize(x) * self.g.fwd(p, c.clone()).unsqueeze_dim::<3>(1)
            + self.b.fwd(p, c).unsqueeze_dim::<3>(1)
    }
}

struct Model {
    s: Shape,
    c1: Lora,
    n1: CondNorm,
    c2: Lora,
    n2: CondNorm,
    id_out: Lora,
    inp: Lora,
    style: Vec<Conformer>,
    style_out: Lora,
    cond: Lora,
    decoder: Vec<Conformer>,
    head: Lora,
}

impl Model {
    fn new(cx: &mut Ctx, s: Shape) -> Self {
        let (d, k, o) = (s.width, s.kernel, s.n_out);
        let band = Some((s.band, s.crop));
        Model {
            s,
            c1: Lora::new(cx, d, o * k),
            n1: CondNorm {
                g: Lora::new(cx, d, o),
                b: Lora::new(cx, d, o),
            },
            c2: Lora::new(cx, d, d * k),
            n2: CondNorm {
                g: Lora::new(cx, d, o),
                b: Lora::new(cx, d, o),
            },
            id_out: Lora::new(cx, s.emb, d),
            inp: Lora::new(cx, d, o),
            style: (0..s.style_layers)
                .map(|_| Conformer::new(cx, &s, None, false))
                .collect(),
            style_out: Lora::new(cx, s.emb, d),
            cond: Lora::new(cx, d, 2 * s.emb),
            decoder: (0..s.decoder_layers)
                .map(|_| Conformer::new(cx, &s, band, true))
                .collect(),
            head: Lora::new(cx, o, d),
        }
    }

    fn loss(&self, p: &Params, x: &Batch) -> Tensor<1> {
        let s = &self.s;
        let (k, half) = (s.kernel, s.kernel / 2);
        let reference = x.reference.clone();
        let c = reference.clone().mean_dim(1).reshape([1, s.n_out]);
        let h = self.c1.fwd(
            p,
            windows(reference.clone(), k, half, half).reshape([1, s.ref_frames, s.n_out * k]),
        );
        let h = relu(self.n1.fwd(p, h, c.clone()));
        let h = self.c2.fwd(
            p,
            windows(h, k, half, half).reshape([1, s.ref_frames, s.width * k]),
        );
        let h = relu(self.n2.fwd(p, h, c));
        let identity = self.id_out.fwd(p, h.mean_dim(1).reshape([1, s.width]));
        let mut h = self.inp.fwd(p, reference);
        for layer in &self.style {
            h = layer.fwd(p, h);
        }
        let style = self.style_out.fwd(p, h.mean_dim(1).reshape([1, s.width]));
        let cond = self.cond.fwd(p, Tensor::cat(vec![identity, style], 1));
        let mut h = x.audio.clone() + cond.unsqueeze_dim::<3>(1);
        for layer in &self.decoder {
            h = layer.fwd(p, h);
        }
        let pred = sigmoid(self.head.fwd(p, h));
        (pred - x.target.clone()).abs().mean()
    }
}

struct Batch {
    reference: Tensor<3>,
    audio: Tensor<3>,
    target: Tensor<3>,
}

fn setup(s: Shape, dt: DType, rand_b: bool) -> (Model, Params, Batch, Device) {
    let dev = Device::ndarray().autodiff();
    let mut cx = Ctx {
        rng: Rng::new(0),
        dt,
        dev: dev.clone(),
        params: Params { p: vec![] },
        rand_b,
    };
    let model = Model::new(&mut cx, s);
    let reference = cx.data([1, s.ref_frames, s.n_out], 0.5).add_scalar(0.5);
    let audio = cx.data([s.batch, s.crop, s.width], 1.5);
    let target = cx.data([s.batch, s.crop, s.n_out], 0.5).add_scalar(0.5);
    (
        model,
        cx.params,
        Batch {
            reference,
            audio,
            target,
        },
        dev,
    )
}

/// torch.optim.Adam (betas 0.9, 0.999, eps 1e-8) over the parameter list.
struct Adam {
    m: Vec<Tensor<2>>,
    v: Vec<Tensor<2>>,
    t: i32,
}

impl Adam {
    fn new(p: &Params) -> Self {
        let z = |t: &Tensor<2>| t.clone().inner().zeros_like();
        Adam {
            m: p.p.iter().map(z).collect(),
            v: p.p.iter().map(z).collect(),
            t: 0,
        }
    }
    fn step(&mut self, p: &mut Params, grads: &Gradients) {
        let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
        self.t += 1;
        let (c1, c2) = (1.0 - b1.powi(self.t), 1.0 - b2.powi(self.t));
        for i in 0..p.p.len() {
            let Some(g) = p.p[i].grad(grads) else {
                continue;
            };
            self.m[i] = self.m[i].clone().mul_scalar(b1) + g.clone().mul_scalar(1.0 - b1);
            self.v[i] = self.v[i].clone().mul_scalar(b2) + g.square().mul_scalar(1.0 - b2);
            let upd = self.m[i].clone().div_scalar(c1)
                / self.v[i].clone().div_scalar(c2).sqrt().add_scalar(eps);
            let new = p.p[i].clone().inner() - upd.mul_scalar(LR);
            p.p[i] = Tensor::from_inner(new).require_grad();
        }
    }
}

/// Which ops keep f64 precision (GRADCHECK_VERBOSE): each prints its error against the exact f64 value.
fn precision_probe(dev: &Device) {
    let third = 1.0f64 / 3.0;
    let t = make(vec![third; 4], [2, 2], dev, DType::F64);
    let err =
        |name: &str, got: f64, want: f64| eprintln!("precision {name}: {:.3e}", (got - want).abs());
    err(
        "from_data",
        t.clone()
            .into_data()
            .try_to_vec::<f64>()
            .unwrap_or_default()[0],
        third,
    );
    err("mean", t.clone().mean().into_scalar::<f64>(), third);
    err("sum", t.clone().sum().into_scalar::<f64>(), 4.0 * third);
    err(
        "add_scalar",
        t.clone().add_scalar(1.0).mean().into_scalar::<f64>(),
        1.0 + third,
    );
    err(
        "mul",
        (t.clone() * t.clone()).mean().into_scalar::<f64>(),
        third * third,
    );
    err(
        "matmul",
        t.clone().matmul(t.clone()).mean().into_scalar::<f64>(),
        2.0 * third * third,
    );
    err(
        "sigmoid",
        burn_tensor::activation::sigmoid(t.clone())
            .mean()
            .into_scalar::<f64>(),
        1.0 / (1.0 + (-third).exp()),
    );
    err(
        "exp",
        t.clone().exp().mean().into_scalar::<f64>(),
        third.exp(),
    );
    err(
        "sqrt",
        t.clone().sqrt().mean().into_scalar::<f64>(),
        third.sqrt(),
    );
    err("abs", t.clone().abs().mean().into_scalar::<f64>(), third);
    err(
        "silu",
        burn_tensor::activation::silu(t.clone())
            .mean()
            .into_scalar::<f64>(),
        third / (1.0 + (-third).exp()),
    );
    err(
        "softmax",
        softmax(t.clone(), 1).mean().into_scalar::<f64>(),
        0.5,
    );
    err(
        "mean_dim",
        t.clone().mean_dim(1).mean().into_scalar::<f64>(),
        third,
    );
}

fn gradcheck() {
    let (model, mut params, x, dev) = setup(Shape::tiny(), DType::F64, true);
    if std::env::var_os("GRADCHECK_VERBOSE").is_some() {
        precision_probe(&dev);
    }
    COMPOSED_ACTIVATIONS.store(true, Ordering::Relaxed);
    let grads = model.loss(&params, &x).backward();
    let mut rng = Rng::new(7);
    let (mut checked, mut max_abs, mut max_rel) = (0, 0f64, 0f64);
    let eps = 1e-6;
    for i in (0..params.p.len()).step_by(3) {
        let shape = params.p[i].dims();
        let g = params.p[i]
            .grad(&grads)
            .map(|g| g.into_data().try_to_vec::<f64>().unwrap_or_default());
        let orig = params.p[i]
            .clone()
            .inner()
            .into_data()
            .try_to_vec::<f64>()
            .unwrap_or_default();
        let j = (rng.next_u64() % orig.len() as u64) as usize;
        let mut fd = [0f64; 2];
        for (si, sign) in [1.0, -1.0].iter().enumerate() {
            let mut v = orig.clone();
            v[j] += sign * eps;
            params.p[i] = make(v, shape, &dev, DType::F64).require_grad();
            fd[si] = model.loss(&params, &x).into_scalar::<f64>();
        }
        params.p[i] = make(orig, shape, &dev, DType::F64).require_grad();
        let num = (fd[0] - fd[1]) / (2.0 * eps);
        let ana = g.and_then(|g| g.get(j).copied()).unwrap_or(0.0);
        let abs = (num - ana).abs();
        if std::env::var_os("GRADCHECK_VERBOSE").is_some() {
            eprintln!("param {i} {shape:?} [{j}]: autodiff {ana:.6e} finite-difference {num:.6e}");
        }
        max_abs = max_abs.max(abs);
        max_rel = max_rel.max(abs / num.abs().max(ana.abs()).max(1e-6));
        checked += 1;
    }
    report_gradcheck("burn-ndarray", checked, max_abs, max_rel);
}

fn main() {
    let opts = Opts::parse();
    if opts.gradcheck {
        gradcheck();
        return;
    }
    let (model, mut params, x, _dev) = setup(Shape::full(), DType::F32, false);
    let trainable = params
        .p
        .iter()
        .map(|t| t.dims().iter().product::<usize>())
        .sum();
    let mut opt = Adam::new(&params);
    let mut losses = vec![];
    let ms = time_steps(opts.warmup, opts.steps, || -> Result<(), ()> {
        let loss = model.loss(&params, &x);
        let grads = loss.backward();
        opt.step(&mut params, &grads);
        losses.push(loss.into_scalar::<f32>() as f64);
        Ok(())
    })
    .unwrap_or_default();
    report_timing(
        "burn-ndarray",
        &ms,
        trainable,
        losses[0],
        losses[losses.len() - 1],
    );
}
