"""The kernels behind :func:`lftorch.translate`: each samples a light field at planned source positions.

- :mod:`.fused` (C++ in ``fused.cpp``, built at first use by :mod:`.build`): both separable passes in one sweep
  over the output rows, reading each needed source line about once; no gradients. The default wherever no
  gradient is needed.
- :mod:`.grid`: two ``torch.nn.functional.grid_sample`` passes; differentiable, any device, the fallback.
- :mod:`.taps`: the rules both share (the band with data, the tie rule of ``nearest``, interpolation taps).
"""
