"""Defaults shared by the library and the command line, in a module light enough for the CLI to import."""

#: ΔMSE_MAX of culling. The thesis's 5·10⁻¹⁰ is for its pooled objective, unverified, on fully trained scenes;
#: with the per-view objective and verification it stops early on the fixtures (39 % removed on snowmiku_plush at
#: −0.10 dB test PSNR). This value is measured on both fixtures, with scale and colour compensation after (see the
#: README): 67.6 % removed on snowmiku_plush at −0.20 dB, 63.1 % on fox at +0.33 dB (test views).
DMSE_MAX = 1.2e-8
