//! Synthesis of the camera image of a point emitter: what the simulated camera publishes.
//!
//! The model (all in gray levels of an 8-bit sensor at fixed exposure):
//! - background `b` plus Gaussian read noise σ_read, quantized;
//! - the emitter as a Gaussian point-spread function of σ_psf pixels whose peak above the
//!   background is `n_e / r²` (the paper's gray value, `n_e` the value at 1 m), times an optional
//!   anisotropy gain `1 − a + a·cos²θ` of the viewing angle θ off the emitter's axis;
//! - photon shot noise on the spot, σ = sqrt(signal / gain) with gain in electrons per gray level;
//! - saturation at 255;
//! - optionally a gamma encoding `255 (v/255)^(1/γ)` of the whole image, what the ISP of an RGB
//!   or "video" camera applies: γ = 1 is a linear sensor, 2.2 the sRGB-like curve that makes
//!   gray values useless as power (`emtrack camera-check` tells the two apart).
//!
//! Generating 307 200 normal samples per frame would cost more CPU than the whole pipeline is
//! allowed, so the background is drawn from a bank of pre-generated noise frames, each frame a
//! random bank entry at a random circular offset (independent pixels within a frame, no
//! repeating pattern between frames); only the spot's window gets fresh noise per frame.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

/// Noise frames kept in the bank.
const BANK: usize = 8;

/// The image formation model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ImageModel {
    /// Background level, gray.
    pub background: f64,
    /// Read noise σ, gray.
    pub read_noise: f64,
    /// Electrons per gray level (shot noise); ∞ turns shot noise off.
    pub gain_e_per_gray: f64,
    /// PSF σ, pixels.
    pub psf_sigma_px: f64,
    /// Peak gray value above background of the emitter seen from 1 m (the paper's `n_e`).
    pub peak_gray_at_1m: f64,
    /// Anisotropy `a` ∈ [0, 1): 0 is an isotropic emitter.
    pub anisotropy: f64,
    /// Gamma of the camera's encoding (1: linear, as a machine-vision mono camera must be).
    pub gamma: f64,
}

impl Default for ImageModel {
    /// A bright LED seen by a fixed-exposure 8-bit camera: it saturates closer than 2.9 m and is
    /// ~25 gray above background at 9 m.
    fn default() -> Self {
        Self {
            background: 12.0,
            read_noise: 1.5,
            gain_e_per_gray: 4.0,
            psf_sigma_px: 1.2,
            peak_gray_at_1m: 2000.0,
            anisotropy: 0.0,
            gamma: 1.0,
        }
    }
}

impl ImageModel {
    /// Peak gray value above background at `range_m`, seen `off_axis_rad` off the emitter axis.
    pub fn peak_above_background(&self, range_m: f64, off_axis_rad: f64) -> f64 {
        let a = self.anisotropy;
        let gain = 1.0 - a + a * off_axis_rad.cos().powi(2);
        self.peak_gray_at_1m * gain / (range_m * range_m)
    }

    /// The `sqrt(n_e)` an estimator using background-subtracted *flux* sees for this emitter
    /// (isotropic part): the flux at 1 m is the peak times `2π σ_psf²`.
    pub fn sqrt_flux_power(&self) -> f64 {
        (self.peak_gray_at_1m * 2.0 * std::f64::consts::PI * self.psf_sigma_px.powi(2)).sqrt()
    }
}

/// Where the emitter appears in one frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spot {
    /// Column of the PSF centre, pixels (integer = pixel centre).
    pub u: f64,
    /// Row of the PSF centre.
    pub v: f64,
    /// Peak above background, gray.
    pub amplitude: f64,
}

/// A glare in one frame: the sun or its reflection, hundreds of saturated pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Glare {
    /// Column of its centre, pixels.
    pub u: f64,
    /// Row of its centre.
    pub v: f64,
    /// Radius of its saturated disc, pixels.
    pub radius_px: f64,
}

/// Renders frames of one image size.
#[derive(Debug)]
pub struct Renderer {
    model: ImageModel,
    width: usize,
    height: usize,
    bank: Vec<Vec<u8>>,
    rng: ChaCha8Rng,
    /// The gamma encoding of every gray level, when γ ≠ 1.
    encoding: Option<[u8; 256]>,
}

fn gray(v: f64) -> u8 {
    v.round().clamp(0.0, 255.0) as u8
}

impl Renderer {
    /// Pre-generates the noise bank (≈ 40 ms for 640×480).
    pub fn new(model: ImageModel, width: usize, height: usize, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let bank = (0..BANK)
            .map(|_| {
                (0..width * height)
                    .map(|_| {
                        let n: f64 = StandardNormal.sample(&mut rng);
                        gray(model.background + model.read_noise * n)
                    })
                    .collect()
            })
            .collect();
        let encoding =
            (model.gamma != 1.0 && model.gamma.is_finite() && model.gamma > 0.0).then(|| {
                std::array::from_fn(|v| gray(255.0 * (v as f64 / 255.0).powf(1.0 / model.gamma)))
            });
        Self {
            model,
            width,
            height,
            bank,
            rng,
            encoding,
        }
    }

    /// The model.
    pub fn model(&self) -> &ImageModel {
        &self.model
    }

    /// Writes one frame (`stride == width`) into the first `width × height` bytes of `out`,
    /// with the emitter at `spot` if visible. A buffer too small for a frame is left untouched.
    pub fn render(&mut self, out: &mut [u8], spot: Option<Spot>) {
        self.render_scene(out, spot.as_slice(), &[]);
    }

    /// [`Renderer::render`] with every light of a scene: point spots, and glares (the sun or
    /// its reflection) drawn over them.
    pub fn render_scene(&mut self, out: &mut [u8], spots: &[Spot], glares: &[Glare]) {
        let n = self.width * self.height;
        let Some(out) = out.get_mut(..n) else {
            return;
        };
        let noise = &self.bank[self.rng.random_range(0..BANK)];
        let offset = self.rng.random_range(0..n);
        out[..n - offset].copy_from_slice(&noise[offset..]);
        out[n - offset..].copy_from_slice(&noise[..offset]);
        for s in spots {
            self.draw_spot(out, *s);
        }
        for g in glares {
            self.draw_glare(out, *g);
        }
        if let Some(encoding) = &self.encoding {
            out.iter_mut().for_each(|v| *v = encoding[*v as usize]);
        }
    }

    /// A disc saturated to 255 out to `radius_px`, then falling off as a Gaussian of σ =
    /// `radius_px / 2` (the glare's halo), added to what is there.
    fn draw_glare(&mut self, out: &mut [u8], g: Glare) {
        if !(g.u.is_finite() && g.v.is_finite() && g.radius_px.is_finite() && g.radius_px > 0.0) {
            return;
        }
        let halo = (g.radius_px / 2.0).max(1.0);
        let reach = g.radius_px + 4.0 * halo;
        let (w, h) = (self.width as f64, self.height as f64);
        if g.u + reach < 0.0 || g.v + reach < 0.0 || g.u - reach > w || g.v - reach > h {
            return;
        }
        let span = |c: f64, hi: usize| {
            let lo = (c - reach).floor().max(0.0) as usize;
            let up = ((c + reach).ceil().max(0.0) as usize).min(hi - 1);
            lo..=up
        };
        for y in span(g.v, self.height) {
            for x in span(g.u, self.width) {
                let r = ((x as f64 - g.u).powi(2) + (y as f64 - g.v).powi(2)).sqrt();
                let i = y * self.width + x;
                out[i] = if r <= g.radius_px {
                    255
                } else {
                    let over = (r - g.radius_px) / halo;
                    gray(out[i] as f64 + 255.0 * (-0.5 * over * over).exp())
                };
            }
        }
    }

    fn draw_spot(&mut self, out: &mut [u8], s: Spot) {
        let m = self.model;
        if !(s.amplitude.is_finite() && s.amplitude > 0.0 && s.u.is_finite() && s.v.is_finite()) {
            return;
        }
        let reach = (4.0 * m.psf_sigma_px).ceil();
        let (x0, x1) = ((s.u - reach).floor(), (s.u + reach).ceil());
        let (y0, y1) = ((s.v - reach).floor(), (s.v + reach).ceil());
        if x1 < 0.0 || y1 < 0.0 || x0 > (self.width - 1) as f64 || y0 > (self.height - 1) as f64 {
            return;
        }
        let clamp = |v: f64, hi: usize| v.max(0.0).min(hi as f64) as usize;
        let inv = 1.0 / (2.0 * m.psf_sigma_px * m.psf_sigma_px);
        let shot = m.gain_e_per_gray.is_finite() && m.gain_e_per_gray > 0.0;
        for y in clamp(y0, self.height - 1)..=clamp(y1, self.height - 1) {
            for x in clamp(x0, self.width - 1)..=clamp(x1, self.width - 1) {
                let (dx, dy) = (x as f64 - s.u, y as f64 - s.v);
                let signal = s.amplitude * (-(dx * dx + dy * dy) * inv).exp();
                if signal < 0.05 {
                    continue;
                }
                let noise = if shot {
                    let z: f64 = StandardNormal.sample(&mut self.rng);
                    z * (signal / m.gain_e_per_gray).sqrt()
                } else {
                    0.0
                };
                let i = y * self.width + x;
                out[i] = gray(out[i] as f64 + signal + noise);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn background_has_the_configured_level_and_noise() {
        let mut r = Renderer::new(ImageModel::default(), 640, 480, 1);
        let mut img = vec![0u8; 640 * 480];
        r.render(&mut img, None);
        let n = img.len() as f64;
        let mean = img.iter().map(|v| *v as f64).sum::<f64>() / n;
        let var = img.iter().map(|v| (*v as f64 - mean).powi(2)).sum::<f64>() / n;
        assert!((mean - 12.0).abs() < 0.05, "mean {mean}");
        // Quantization adds 1/12 to the variance.
        assert!(
            (var.sqrt() - (1.5f64.powi(2) + 1.0 / 12.0).sqrt()).abs() < 0.05,
            "σ {}",
            var.sqrt()
        );
    }

    #[test]
    fn consecutive_frames_do_not_repeat() {
        let mut r = Renderer::new(ImageModel::default(), 64, 48, 2);
        let (mut a, mut b) = (vec![0u8; 64 * 48], vec![0u8; 64 * 48]);
        r.render(&mut a, None);
        r.render(&mut b, None);
        assert_ne!(a, b);
    }

    #[test]
    fn the_spot_has_the_configured_peak_and_flux_and_saturates_when_close() {
        let model = ImageModel {
            read_noise: 0.0,
            gain_e_per_gray: f64::INFINITY,
            ..ImageModel::default()
        };
        let mut r = Renderer::new(model, 640, 480, 3);
        let mut img = vec![0u8; 640 * 480];
        let amp = model.peak_above_background(5.0, 0.0);
        assert!((amp - 80.0).abs() < 1e-9);
        r.render(
            &mut img,
            Some(Spot {
                u: 300.0,
                v: 200.0,
                amplitude: amp,
            }),
        );
        assert_eq!(img[200 * 640 + 300], gray(12.0 + 80.0));
        let flux: f64 = img.iter().map(|v| *v as f64 - 12.0).sum();
        let want = amp * 2.0 * std::f64::consts::PI * 1.2f64.powi(2);
        assert!((flux - want).abs() < 0.02 * want, "flux {flux} vs {want}");
        r.render(
            &mut img,
            Some(Spot {
                u: 300.0,
                v: 200.0,
                amplitude: model.peak_above_background(1.0, 0.0),
            }),
        );
        assert_eq!(img[200 * 640 + 300], 255);
    }

    #[test]
    fn spots_off_the_image_or_nonsense_draw_nothing() {
        let mut r = Renderer::new(ImageModel::default(), 32, 32, 4);
        let mut img = vec![0u8; 32 * 32];
        for s in [
            Spot {
                u: -100.0,
                v: 5.0,
                amplitude: 100.0,
            },
            Spot {
                u: f64::NAN,
                v: 5.0,
                amplitude: 100.0,
            },
            Spot {
                u: 5.0,
                v: 5.0,
                amplitude: -3.0,
            },
        ] {
            r.render(&mut img, Some(s));
            assert!(img.iter().all(|v| *v < 40), "{s:?}");
        }
        // Half on the image: clipped, no panic.
        r.render(
            &mut img,
            Some(Spot {
                u: -1.0,
                v: 31.5,
                amplitude: 100.0,
            }),
        );
        assert!(img[31 * 32] > 40);
    }

    #[test]
    fn a_glare_saturates_hundreds_of_pixels_and_two_spots_are_both_drawn() {
        let mut r = Renderer::new(ImageModel::default(), 200, 100, 5);
        let mut img = vec![0u8; 200 * 100];
        let spots = [
            Spot {
                u: 20.0,
                v: 20.0,
                amplitude: 150.0,
            },
            Spot {
                u: 60.0,
                v: 70.0,
                amplitude: 90.0,
            },
        ];
        let glare = Glare {
            u: 150.0,
            v: 50.0,
            radius_px: 10.0,
        };
        r.render_scene(&mut img, &spots, &[glare]);
        let saturated = img.iter().filter(|v| **v == 255).count();
        // π 10² ≈ 314 pixels inside the disc, and the halo's first pixel out (its added 255 ·
        // e^(−(0.5/5)²/2) over the background saturates): π 11² ≈ 380, and the two spots' peaks.
        assert!((300..=460).contains(&saturated), "{saturated} saturated");
        assert!(img[20 * 200 + 20] > 130 && img[70 * 200 + 60] > 80);
        // Off the image, or nonsense: nothing drawn, no panic.
        for g in [
            Glare { u: -100.0, ..glare },
            Glare {
                radius_px: f64::NAN,
                ..glare
            },
        ] {
            r.render_scene(&mut img, &[], &[g]);
            assert!(img.iter().all(|v| *v < 60), "{g:?}");
        }
    }

    #[test]
    fn a_gamma_encoding_bends_the_gray_values_and_gamma_one_leaves_them() {
        let spot = Some(Spot {
            u: 10.0,
            v: 10.0,
            amplitude: 100.0,
        });
        let quiet = ImageModel {
            read_noise: 0.0,
            gain_e_per_gray: f64::INFINITY,
            ..ImageModel::default()
        };
        let mut img = vec![0u8; 32 * 32];
        Renderer::new(quiet, 32, 32, 5).render(&mut img, spot);
        assert_eq!((img[0], img[10 * 32 + 10]), (12, 112));
        let encoded = ImageModel {
            gamma: 2.2,
            ..quiet
        };
        Renderer::new(encoded, 32, 32, 5).render(&mut img, spot);
        // 255 · (12/255)^(1/2.2) = 63.56, 255 · (112/255)^(1/2.2) = 175.44.
        assert_eq!((img[0], img[10 * 32 + 10]), (64, 175));
    }

    #[test]
    fn anisotropy_dims_the_emitter_off_axis() {
        let m = ImageModel {
            anisotropy: 0.5,
            ..ImageModel::default()
        };
        assert!((m.peak_above_background(1.0, 0.0) - 2000.0).abs() < 1e-9);
        assert!((m.peak_above_background(1.0, std::f64::consts::FRAC_PI_2) - 1000.0).abs() < 1e-6);
    }
}
