"""The kernels behind :func:`lftorch.translate`: each samples a light field at planned source positions.

- :mod:`.fused` (C++ in ``fused.cpp``, built at first use by :mod:`.build`): both separable passes in one sweep
  over the output rows, reading each needed source line about once; no gradients. The default wherever no
  gradient is needed. Its tables (which source rows and columns each output line reads, with which weights)
  come from ``tables.cpp``, which follows :mod:`.taps`'s rules step for step.
- :mod:`.grid`: two ``torch.nn.functional.grid_sample`` passes; differentiable, any device, the fallback.
- :mod:`.taps`: the rules both share (the band with data, the tie rule of ``nearest``, interpolation taps).
- ``probe.cpp``: not a kernel; ``lftorch bench``'s read probe (the floor's time to read the needed values once).
"""
