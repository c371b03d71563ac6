"""The kernels behind :func:`lftorch.translate`: each samples a light field at planned source positions.

- :mod:`.fused` (C++ in ``fused.cpp``, built at first use by :mod:`.build`): both separable passes in one sweep
  over the output rows, reading each needed source line about once; no gradients. The default wherever no
  gradient is needed. Its tables (which source rows and columns each output line reads, with which weights)
  come from ``tables.cpp``, which follows :mod:`.taps`'s rules step for step.
- :mod:`.grid`: two ``torch.nn.functional.grid_sample`` passes; differentiable, any device, the fallback.
- :mod:`.taps`: the one definition of the interpolation rules (the band with data, the tie rule of ``nearest``,
  the taps per mode and their offsets, Keys' cubic and its ``a``): ``tables.cpp`` receives its constants with every
  call, the ``grid_sample`` path, the ONNX graph, the bench's peer and the tests' reference import them.
- :mod:`.output`: the fused kernel's fresh outputs (``torch.empty``, a large untouched one advised as transparent
  huge pages, so that its pages are mapped 2 MiB at a time rather than faulted in 4 KiB at a time).
- :mod:`.build`: compiles the C++ sources once per compiler and vector path (scalar, AVX2, AVX-512; the CPU picks)
  into a verified cache; :mod:`.entry`: a kernel's library, loaded through it once per process with its entry points
  declared from one table, and the status/message call of an entry point (:func:`.entry.invoke`).
- :mod:`.depth` (C++ in ``depth.cpp``): :func:`lftorch.depth_translate`'s fast path (the surface each ray meets,
  seeded eight rays at a time on AVX2; the visibility-weighted taps, eight rays of a row at a time), the torch
  path's operations repeated in float32; no gradients.
- ``probe.cpp``: not a kernel; ``lftorch bench``'s read probe (the floor's time to read the needed values once).
"""
