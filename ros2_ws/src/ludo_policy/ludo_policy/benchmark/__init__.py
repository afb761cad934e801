"""``ludo benchmark``: suites of (method, split, seed) cells, run resumably on a local pool or Ray.

``suites`` (which rows make each paper table), ``cells`` (train + evaluate one cell), ``runner``
(the pool / Ray and the retry), ``tables`` + ``paper_numbers`` (tables.md), ``cli``.
"""
