"""The fit's figures: a confusion matrix per fit, the t-SNE of the feature sets, the served
model's reliability diagram. Each writes one PNG (matplotlib, headless)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from sklearn.metrics import confusion_matrix

from surrogate.fitting import ACTIONS, Fit


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_confusion(fit: Fit, path: Path) -> None:
    plt = _plt()
    pred = np.asarray(fit.classes)[np.argmax(fit.proba, axis=1)]
    matrix = confusion_matrix(fit.y_true, pred, labels=range(len(ACTIONS)))
    fig, ax = plt.subplots(figsize=(5.2, 4.4))
    shares = matrix / np.maximum(matrix.sum(axis=1, keepdims=True), 1)
    ax.imshow(shares, cmap="Blues", vmin=0, vmax=1)
    for i in range(len(ACTIONS)):
        for j in range(len(ACTIONS)):
            ax.text(j, i, str(matrix[i, j]), ha="center", va="center",
                    color="white" if shares[i, j] > 0.6 else "black", fontsize=8)  # fmt: skip
    ax.set_xticks(range(len(ACTIONS)), ACTIONS, rotation=30, fontsize=8)
    ax.set_yticks(range(len(ACTIONS)), ACTIONS, fontsize=8)
    ax.set_xlabel("predicted")
    ax.set_ylabel("teacher")
    s = fit.scores
    ax.set_title(
        f"{fit.model} · {fit.features} · {fit.preprocessing}\n"
        f"acc {s['accuracy']:.3f} · macro-F1 {s['macro_f1']:.3f}",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_tsne(
    matrices: dict[str, np.ndarray], y: np.ndarray, path: Path, rows: int, seed: int
) -> None:
    from sklearn.manifold import TSNE
    from sklearn.preprocessing import StandardScaler

    plt = _plt()
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(y), min(rows, len(y)), replace=False)
    fig, axes = plt.subplots(1, len(matrices), figsize=(5.5 * len(matrices), 5))
    axes = np.atleast_1d(axes)
    for ax, (name, X) in zip(axes, matrices.items(), strict=True):
        Z = StandardScaler().fit_transform(X[pick])
        Z = Z[:, np.nanstd(Z, axis=0) > 0]
        emb = TSNE(n_components=2, init="pca", random_state=seed, perplexity=30).fit_transform(Z)
        for a, label in enumerate(ACTIONS):
            m = y[pick] == a
            ax.scatter(emb[m, 0], emb[m, 1], s=4, label=label, alpha=0.7)
        ax.set_title(f"t-SNE of the {name} features ({len(pick)} rows)")
        ax.set_xticks([])
        ax.set_yticks([])
    axes[-1].legend(markerscale=3, fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_reliability(fit: Fit, path: Path) -> None:
    plt = _plt()
    top = fit.proba.max(axis=1)
    correct = np.asarray(fit.classes)[np.argmax(fit.proba, axis=1)] == fit.y_true
    edges = np.linspace(0.0, 1.0, 11)
    which = np.clip(np.digitize(top, edges) - 1, 0, 9)
    centres, accuracy, counts = [], [], []
    for b in range(10):
        m = which == b
        if m.any():
            centres.append(float(top[m].mean()))
            accuracy.append(float(correct[m].mean()))
            counts.append(int(m.sum()))
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(5, 6), sharex=True, height_ratios=(3, 1))
    ax.plot([0, 1], [0, 1], "k--", lw=1, label="perfectly calibrated")
    ax.plot(centres, accuracy, "o-", label="surrogate")
    ax.set_ylabel("agreement with the teacher")
    ax.set_title(f"reliability: {fit.model} on {fit.features} features (held-out episodes)")
    ax.legend(fontsize=8)
    bx.bar(edges[:-1] + 0.05, np.bincount(which, minlength=10), width=0.09)
    bx.set_xlabel("top class probability")
    bx.set_ylabel("requests")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
