"""A transcription of PsychoPy's QuestObject (psychopy/contrib/quest.py: `__init__`,
`recompute`, `update`, `quantile`, `mean`) and of QuestHandler's trial placement
(psychopy/data/staircase.py: the first trial at startVal, then `_intensity` clipped to
minVal/maxVal), kept as close to the original as numpy 2 allows, as the reference that
server/experiments/quest.py is checked against (test_quest.py). Not used by the product.

Copyright (c) 1996-2002 Denis G. Pelli; (c) 1996-9 David Brainard; (c) 2004-7 Andrew D. Straw.
All rights reserved. Redistribution and use in source and binary forms, with or without
modification, are permitted provided that the following conditions are met: a. Redistributions
of source code must retain the above copyright notice, this list of conditions and the following
disclaimer. b. Redistributions in binary form must reproduce the above copyright notice, this
list of conditions and the following disclaimer in the documentation and/or other materials
provided with the distribution. c. Neither the name of the Enthought nor the names of its
contributors may be used to endorse or promote products derived from this software without
specific prior written permission. THIS SOFTWARE IS PROVIDED BY THE COPYRIGHT HOLDERS AND
CONTRIBUTORS "AS IS" AND ANY EXPRESS OR IMPLIED WARRANTIES, INCLUDING, BUT NOT LIMITED TO, THE
IMPLIED WARRANTIES OF MERCHANTABILITY AND FITNESS FOR A PARTICULAR PURPOSE ARE DISCLAIMED.
"""

from __future__ import annotations

import math

import numpy as num


class QuestObject:
    def __init__(self, tGuess, tGuessSd, pThreshold, beta, delta, gamma, grain=0.01, range=None):  # type: ignore[no-untyped-def]
        grain = float(grain)
        if range is None:
            dim = 500
        else:
            dim = range / grain
            dim = 2 * math.ceil(dim / 2.0)
        self.tGuess, self.tGuessSd, self.pThreshold = tGuess, tGuessSd, pThreshold
        self.beta, self.delta, self.gamma, self.grain, self.dim = beta, delta, gamma, grain, dim
        self.recompute()

    def recompute(self):  # type: ignore[no-untyped-def]
        self.i = num.arange(-self.dim / 2, self.dim / 2 + 1)
        self.x = self.i * self.grain
        self.pdf = num.exp(-0.5 * (self.x / self.tGuessSd) ** 2)
        self.pdf = self.pdf / num.sum(self.pdf)
        i2 = num.arange(-self.dim, self.dim + 1)
        self.x2 = i2 * self.grain
        d, g, b = self.delta, self.gamma, self.beta
        self.p2 = d * g + (1 - d) * (1 - (1 - g) * num.exp(-(10 ** (b * self.x2))))
        index = num.nonzero(self.p2[1:] - self.p2[:-1])[0]
        self.xThreshold = num.interp([self.pThreshold], self.p2[index], self.x2[index])[0]
        self.p2 = d * g + (1 - d) * (
            1 - (1 - g) * num.exp(-(10 ** (b * (self.x2 + self.xThreshold))))
        )
        self.s2 = num.array(((1 - self.p2)[::-1], self.p2[::-1]))
        self.intensity, self.response = [], []
        eps = 1e-14
        pL = self.p2[0]
        pH = self.p2[-1]
        pE = (
            pH * math.log(pH + eps)
            - pL * math.log(pL + eps)
            + (1 - pH + eps) * math.log(1 - pH + eps)
            - (1 - pL + eps) * math.log(1 - pL + eps)
        )
        pE = 1 / (1 + math.exp(pE / (pL - pH)))
        self.quantileOrder = (pE - pL) / (pH - pL)

    def update(self, intensity, response):  # type: ignore[no-untyped-def]
        inten = max(-1e10, min(1e10, intensity))
        ii = len(self.pdf) + self.i - round((inten - self.tGuess) / self.grain) - 1
        if ii[0] < 0 or ii[-1] > self.s2.shape[1]:
            ii = ii - ii[0] if ii[0] < 0 else ii + self.s2.shape[1] - ii[-1] - 1
        self.pdf = self.pdf * self.s2[response, ii.astype(num.int_)]
        self.intensity.append(intensity)
        self.response.append(response)

    def quantile(self, quantileOrder=None):  # type: ignore[no-untyped-def]
        if quantileOrder is None:
            quantileOrder = self.quantileOrder
        p = num.cumsum(self.pdf)
        m1p = num.concatenate(([-1], p))
        index = num.nonzero(m1p[1:] - m1p[:-1])[0]
        return self.tGuess + num.interp([quantileOrder * p[-1]], p[index], self.x[index])[0]

    def mean(self):  # type: ignore[no-untyped-def]
        return self.tGuess + num.sum(self.pdf * self.x) / num.sum(self.pdf)


def handler_intensities(start, sd, responses, min_val=None, max_val=None, **kw):  # type: ignore[no-untyped-def]
    """QuestHandler(startVal=start, startValSd=sd, method='quantile', ...): the intensity of
    each trial given the responses (1/0) to the previous ones."""
    q = QuestObject(start, sd, kw.get("p_threshold", 0.82), kw.get("beta", 3.5),
                    kw.get("delta", 0.01), kw.get("gamma", 0.5), kw.get("grain", 0.01),
                    kw.get("range"))  # fmt: skip
    out = [float(start)]
    for r in responses:
        q.update(out[-1], r)
        nxt = q.quantile()
        if max_val is not None and nxt > max_val:
            nxt = max_val
        elif min_val is not None and nxt < min_val:
            nxt = min_val
        out.append(float(nxt))
    return out, q
