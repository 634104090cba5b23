"""Defaults shared by the library and the command line, in a module light enough for the CLI to import."""

#: ΔMSE_MAX of culling. The thesis's 5·10⁻¹⁰ is for its pooled objective, unverified, on fully trained scenes;
#: with the per-view objective and verification it stops early on the fixtures (39 % removed on snowmiku_plush at
#: −0.10 dB test PSNR). This value is measured on both fixtures, with scale compensation after (see the README).
DMSE_MAX = 6e-9
