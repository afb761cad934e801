"""``ludo policy``: evaluate active-observation policies on the cached per-view tables.

``ludo policy eval --method {passive,random,forward,oracle} --split K --artifacts ART`` loads the
split's train and test ``ViewTables`` (``ludo_sim.aod.tables.load_tables``), rolls out
``--episodes`` seeded episodes per part with ``ludo_policy.evaluate.evaluate``, prints a table
and writes ``{"train": {...}, "test": {...}, "config": {...}}`` to ``--json``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from ludo_msgs_py.cli_types import (
    EXIT_FAILURE,
    EXIT_USAGE,
    add_config,
    dataset_root,
    episodes_int,
    fail,
    int_at_least,
    json_file,
    output_file,
    policy_run,
    threads_int,
)
from ludo_policy.methods import HEURISTIC_NAMES as METHODS
from ludo_policy.methods import TRAIN_TUNED_NAMES, build_policy
from ludo_policy.run_manifest import run_method
from ludo_policy.trained import load_run_policy
from ludo_sim.aod.options import add_episode_options, env_config_from_args
from ludo_sim.files import atomic_write
from ludo_sim.splits import SPLIT_HELP, SPLIT_IDS

PARTS = ('train', 'test')


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        'policy',
        help='train, evaluate and compare active-observation policies; probe what views tell',
        description='Active-observation policies over the cached per-view tables.',
    )
    sub = parser.add_subparsers(dest='policy_command', metavar='SUBCOMMAND', required=True)
    add_eval_parser(sub)
    add_train_parser(sub)
    add_compare_parser(sub)
    add_probe_parser(sub)


def _add_cache_arguments(p: argparse.ArgumentParser) -> None:
    """--data, --split, --artifacts: where the per-view cache of a split is read from."""
    p.add_argument(
        '--data',
        type=dataset_root,
        metavar='ROOT',
        help='dataset root: the tables must have been built from it (checked; the cache is read)',
    )
    p.add_argument('--split', type=int, choices=tuple(SPLIT_IDS), default=1, help=SPLIT_HELP)
    p.add_argument(
        '--artifacts', metavar='ART', required=True, help='artifacts directory holding cache/'
    )


def add_eval_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        'eval',
        help='roll out a heuristic or the oracle on train and test tables, report the metrics',
        description='Roll out N seeded episodes per part (train, test) and report return '
        '(discounted, eq. 5), recognition rate and movement distance; out-of-bounds episodes are '
        'excluded from the metrics and counted. Needs the per-view cache: '
        '`ludo cache build --data ROOT --split K --artifacts ART`.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        '--method',
        choices=METHODS,
        help='heuristic or reference policy to evaluate (or --policy RUN/)',
    )
    p.add_argument(
        '--policy',
        type=policy_run,
        metavar='RUN/',
        help='a trained policy run directory (learned policies)',
    )
    _add_cache_arguments(p)
    p.add_argument('--episodes', type=episodes_int, default=3000, help='episodes per part')
    p.add_argument(
        '--seed', type=int, default=0, help='seed of start views and of the random policy'
    )
    p.add_argument('--json', metavar='FILE', type=json_file, help='write the results here')
    add_episode_options(p)
    p.add_argument('--parts', default='train,test', help='comma-separated parts to evaluate')
    p.add_argument(
        '--batch-size', type=int_at_least(1, 65536), default=1024, help='episodes stepped at once'
    )
    p.add_argument(
        '--records',
        action='store_true',
        help='add one record per episode (env, start/final view, actions, recognised, return) '
        'to the JSON, the same records `ludo run --json` writes',
    )
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.set_defaults(func=run_eval)
    return p


def add_train_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    from ludo_policy.learners.config import CONFIGS, DEFAULT_METHOD  # torch-free
    from ludo_policy.methods import LEARNED_NAMES

    p = sub.add_parser(
        'train',
        help=f'train a learned policy ({DEFAULT_METHOD} by default; the paper\'s WMPL, MAP, MTL, '
        'SSL-MAP, IBE-MAP, world-model variants, SB3 DQN)',
        description='Train on the cached train tables of a split, evaluating on train and test '
        'environments after every epoch. Writes RUN/config.json, curves.csv/png, tb/ '
        '(TensorBoard), checkpoint.pt (resume) and policy.pt (the epoch with the best '
        'train-environment strict return: on held-out train environments with '
        '--set val_fraction=0.2). Needs `ludo cache build` first.',
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        '--method',
        choices=LEARNED_NAMES,
        default=DEFAULT_METHOD,
        help=f'learned method. The default, {DEFAULT_METHOD}, is not in the paper: WMPL with full '
        'backups over every action, Double DQN targets, the classifier confidence as an input, '
        'moves masked to the data region, and the epoch and a stop bias chosen on held-out '
        'train environments. The paper\'s methods keep their names: wmpl (the paper\'s WMPL), '
        'map, mtl, ssl-map, ibe-map',
    )
    _add_cache_arguments(p)
    add_config(
        p,
        CONFIGS,
        'quick',
        notes='demo = a third of quick\'s episodes, paper = 100 x 3000 episodes',
    )
    p.add_argument(
        '--seed',
        type=int,
        default=0,
        help='seed of networks, exploration, environments, evaluation',
    )
    p.add_argument('--out', metavar='RUN/', required=True, help='run directory to write')
    p.add_argument(
        '--resume', action='store_true', help='continue the run in --out from its last checkpoint'
    )
    p.add_argument(
        '--set',
        metavar='FIELD=VALUE',
        action='append',
        default=[],
        help='override a LearnerConfig field (repeatable), e.g. --set zeta=0.5',
    )
    p.add_argument('--threads', type=threads_int, default=1, help='torch threads')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.set_defaults(func=run_train)
    return p


def add_compare_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        'compare',
        help='one table of methods over seeds (mean +- 95 %% CI) from eval JSONs',
        description='Group `ludo policy eval --json` files by method (file name '
        'METHOD-sSEED.json, or the method recorded inside) and print mean +- 95 % CI over seeds '
        'of return, recognition, distance, '
        'out-of-bounds share and strict recognition, train and test.',
    )
    p.add_argument('files', nargs='+', metavar='EVAL.json', help='evaluation results')
    p.add_argument('--order', default='', help='comma-separated method order of the rows')
    p.add_argument(
        '--gap',
        default='wmpl',
        help='report the share of the passive -> clear-view strict-recognition '
        'gap (test) this method closes',
    )
    p.add_argument(
        '--separation',
        metavar='METHOD',
        help='add a sentence, computed from the numbers, saying whether METHOD\'s test return '
        'is separated from passive\'s and confident-stop\'s (95 %% CIs that do not overlap: over '
        'seeds, or over the episodes of a single evaluation) or not',
    )
    p.add_argument(
        '--out', metavar='FILE', type=output_file(), help='also write the markdown table here'
    )
    p.add_argument(
        '--curves',
        metavar='RUN/',
        nargs='+',
        default=[],
        help='learner run directories: plot their train/test return over training episodes '
        '(mean over seeds, min-max band) with the EVAL.json methods as reference lines',
    )
    p.add_argument(
        '--plot', metavar='PNG', default='curves.png', help='where --curves writes its figure'
    )
    p.add_argument(
        '--tradeoff',
        metavar='PNG',
        type=output_file(),
        help='also draw test strict recognition against test distance (who finds the clear '
        'view, at what flying cost): one marker per method and results folder, the folder '
        'name (e.g. res/a-1/) naming the world and split',
    )
    p.set_defaults(func=run_compare)
    return p


def add_probe_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        'probe',
        help='how well each observation input predicts "the classifier is right here" and '
        '"the target is occluded" (logistic probes, train -> test AUC)',
        description='Fit one logistic regression per (input, question) on the views of the '
        'train environments and report ROC AUC on train and test views. A policy can only '
        'learn when to stop from an input that predicts the classifier being right on test '
        'environments. Inputs: confidence, raw and purified features, their norm, the box.',
    )
    _add_cache_arguments(p)
    p.add_argument(
        '--policy',
        type=policy_run,
        metavar='RUN/',
        help='also read a trained Q-policy\'s values at the first decision of evaluator '
        'episodes, by start occlusion: the value of the action it takes against the return it '
        'then earns (its over-estimation), its value of stopping against what stopping pays',
    )
    p.add_argument(
        '--world-model',
        metavar='RUN/',
        help='also ask a JEPA-family run\'s feature predictor l_psi (its last checkpoint) where '
        'each move from a start view leads: cosine to the true next features against copying '
        'the current ones, and whether ranking moves by its predictions finds a view the '
        'classifier gets right more often than a random move (train and test environments)',
    )
    p.add_argument(
        '--agreement',
        action='store_true',
        help='also report, after one move, how often the classifier is right at the view it '
        'lands on, by its confidence there, when its label agrees or disagrees with the label '
        'at the view it left (what a policy with memory can use: label_input)',
    )
    p.add_argument(
        '--episodes',
        type=episodes_int,
        default=3000,
        help='episodes per part for --policy; start views per part for --world-model '
        '(default: 3000)',
    )
    p.add_argument(
        '--seed',
        type=int,
        default=0,
        help='evaluation seed for --policy and --world-model (default: 0)',
    )
    p.add_argument('--json', metavar='FILE', type=json_file, help='also write the rows here')
    p.set_defaults(func=run_probe)
    return p


def run_probe(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from ludo_policy.probe import (
        first_decision_values,
        format_probes,
        format_values,
        rows_to_json,
        run_probes,
    )

    if args.world_model and not Path(args.world_model).is_dir():
        return fail(
            'policy probe', f'--world-model {args.world_model}: no such run directory', EXIT_USAGE
        )
    try:
        train, test = _load_part(args, 'train'), _load_part(args, 'test')
    except _CliError as exc:
        return fail('policy probe', str(exc), exc.code)
    rows = run_probes(train, test)
    print(format_probes(rows))
    payload: dict[str, Any] = {'split': args.split, 'rows': rows_to_json(rows)}
    if args.policy:
        from ludo_policy.trained import load_run_policy
        from ludo_sim.aod.core import EnvConfig

        values = []
        try:
            for part, tables in (('train', train), ('test', test)):
                policy, _ = load_run_policy(args.policy, tables)
                # the run's own environment (SB3 runs: the evaluator's default, as `policy eval`)
                config = getattr(policy, 'env_config', None) or EnvConfig()
                values += first_decision_values(
                    policy, tables, config, part, args.episodes, args.seed
                )
        except (ValueError, FileNotFoundError) as exc:
            return fail('policy probe', f'--policy {args.policy}: {exc}', EXIT_USAGE)
        print()
        print(format_values(values))
        payload.update(policy=str(args.policy), values=[asdict(v) for v in values])
    if args.agreement:
        from ludo_policy.probe import agreement_rows, format_agreement

        agreement = agreement_rows(train, 'train') + agreement_rows(test, 'test')
        print()
        print(format_agreement(agreement))
        payload.update(agreement=[asdict(r) for r in agreement])
    if args.world_model:
        from ludo_policy.probe import format_world_model, world_model_rows

        try:
            model = world_model_rows(args.world_model, train, test, args.episodes, args.seed)
        except (ValueError, FileNotFoundError) as exc:
            return fail('policy probe', f'--world-model {args.world_model}: {exc}', EXIT_USAGE)
        print()
        print(format_world_model(model))
        payload.update(
            world_model_run=str(args.world_model), world_model=[asdict(r) for r in model]
        )
    if args.json:
        Path(args.json).write_text(json.dumps(payload, indent=2) + '\n')
        print(f'wrote {args.json}')
    return 0


def run_compare(args: argparse.Namespace) -> int:
    from ludo_policy.compare import (
        collect,
        format_markdown,
        format_occlusion_markdown,
        gap_closed,
        plot_curves,
        separation,
    )

    files = [Path(f) for f in args.files]
    missing = [str(f) for f in files if not f.is_file()]
    if missing:
        return fail('policy compare', f'no such file: {", ".join(missing)}', EXIT_USAGE)
    try:
        table = collect(files)
    except ValueError as exc:
        return fail('policy compare', str(exc), EXIT_USAGE)
    order = [m for m in args.order.split(',') if m]
    text = format_markdown(table, order)
    occlusion = format_occlusion_markdown(table, order)
    if len(occlusion.splitlines()) > 2:
        text += '\n\n' + occlusion
    share = gap_closed(table, args.gap)
    if share is not None:
        text += (
            f'\n\n{args.gap} closes {100 * share:.0f} % of the passive -> clear-view gap in '
            f'strict test recognition.'
        )
    if args.separation:
        if args.separation not in table:
            return fail(
                'policy compare',
                f'--separation {args.separation}: no such method among the files',
                EXIT_USAGE,
            )
        sentence = separation(table, args.separation)
        if sentence is not None:
            text += '\n\n' + sentence
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text + '\n')
    if args.tradeoff:
        from ludo_policy.benchmark.report import tradeoff_chart, tradeoff_points
        from ludo_policy.compare import tradeoff_records

        groups = sorted({f.resolve().parent.name for f in files})
        png = tradeoff_chart(
            Path(args.tradeoff),
            tradeoff_points(tradeoff_records(files)),
            f'test strict recognition against test distance ({", ".join(groups)}; '
            'mean ± 95 % CI over seeds)',
        )
        print(f'wrote {png}')
    if args.curves:
        learned = {run_method(run) for run in args.curves}
        try:
            png = plot_curves(
                [Path(r) for r in args.curves],
                Path(args.plot),
                {m: v for m, v in table.items() if m not in learned},
            )
        except ValueError as exc:
            return fail('policy compare', str(exc), EXIT_USAGE)
        print(f'wrote {png}')
    return 0


def _set_overrides(items: list[str]) -> dict[str, str]:
    """``--set FIELD=VALUE`` items as a dict (a malformed one: _CliError, exit 2)."""
    overrides: dict[str, str] = {}
    for item in items:
        name, sep, value = item.partition('=')
        if not sep or not name:
            raise _CliError(f'--set {item!r}: expected FIELD=VALUE', EXIT_USAGE)
        overrides[name.strip()] = value.strip()
    return overrides


def _writable_run_dir(out: Path) -> None:
    """Create ``out`` and prove a file can be written there, before any training starts."""
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / '.write-test'
        probe.write_text('')
        probe.unlink()
    except OSError as exc:
        raise _CliError(
            f'--out {out}: cannot write there ({exc.strerror or exc})', EXIT_USAGE
        ) from None


def _train_thumbnails(args: argparse.Namespace, train_tables: Any) -> Any:
    """The train part's cached thumbnails (a cache built without ``--thumbnails`` is a missing
    input, exit 2; a damaged one a failure, exit 1)."""
    from ludo_perception.cache import cache_dir
    from ludo_perception.thumbnails import load_thumbnails

    try:
        return load_thumbnails(
            cache_dir(args.artifacts, args.split, 'train'),
            train_tables.num_envs,
            train_tables.num_views,
        )
    except FileNotFoundError as exc:
        raise _CliError(str(exc), EXIT_USAGE) from None
    except ValueError as exc:
        raise _CliError(str(exc), EXIT_FAILURE) from None


def run_train(args: argparse.Namespace) -> int:
    try:
        overrides = _set_overrides(args.set)
    except _CliError as exc:
        return fail('policy train', str(exc), exc.code)
    if args.threads < 1:
        return fail('policy train', f'--threads must be >= 1, got {args.threads}', EXIT_USAGE)
    from ludo_policy.methods import SB3_METHODS, run_config

    try:
        cfg = run_config(args.method, args.config, seed=args.seed, threads=args.threads)
        cfg = cfg.with_overrides(overrides)
    except ValueError as exc:
        return fail('policy train', str(exc), EXIT_USAGE)
    out = Path(args.out)
    saved = run_method(out) if args.resume else None
    if saved is not None and saved != cfg.method:
        return fail(
            'policy train',
            f'--resume: {out} is a {saved} run, not {cfg.method} (without --method the default '
            f'{_default_method()} is trained); pass --method {saved} to continue it',
            EXIT_USAGE,
        )
    try:
        _writable_run_dir(out)
        train_tables = _load_part(args, 'train')
        test_tables = _load_part(args, 'test')
    except _CliError as exc:
        return fail('policy train', str(exc), exc.code)
    thumbnails = None
    if cfg.aux == 'pixel':  # predictive coding reconstructs pixels: the cache's thumbnails
        try:
            thumbnails = _train_thumbnails(args, train_tables)
        except _CliError as exc:
            return fail('policy train', str(exc), exc.code)
        cfg = cfg.with_overrides({'thumbnail_size': str(thumbnails.shape[2])})
    print(
        f'training {_method_label(args.method)}: config {args.config}, seed {args.seed} -> {out}',
        flush=True,  # before the progress bar and the learner's own lines
    )
    started = time.perf_counter()
    try:
        if args.method in SB3_METHODS:
            from ludo_policy.sb3_baseline import train_sb3

            train_sb3(
                cfg, train_tables, out, progress=not args.no_progress, test_tables=test_tables
            )
        else:
            from ludo_policy.learners.loop import train

            train(
                cfg,
                train_tables,
                test_tables,
                out,
                resume=args.resume,
                progress=not args.no_progress,
                thumbnails=thumbnails,
            )
    except (ValueError, FileExistsError) as exc:
        return fail('policy train', str(exc), EXIT_USAGE)
    except KeyboardInterrupt:
        print(
            'ludo policy train: interrupted; '
            f'the last finished epoch is in {out} (continue with --resume)',
            file=sys.stderr,
        )
        return 130
    print(
        f'trained {args.method} (config {args.config}, seed {args.seed}) in '
        f'{time.perf_counter() - started:.1f} s -> {out}'
    )
    return 0


def _default_method() -> str:
    from ludo_policy.learners.config import DEFAULT_METHOD

    return DEFAULT_METHOD


def _method_label(method: str) -> str:
    """The method as the start line of `ludo policy train` names it (the default says so, and
    which option trains the paper's WMPL instead)."""
    if method == _default_method():
        return f'{method} (the default; paper WMPL is --method wmpl)'
    return method


def _load_part(args: argparse.Namespace, part: str) -> Any:
    """The cached tables of one part, or an error line naming the command that builds them."""
    from ludo_perception.cache import cache_dir
    from ludo_perception.sources import tables_data_problem
    from ludo_sim.aod.tables import load_tables

    data = getattr(args, 'data', None) or 'ROOT'
    build_hint = (
        f'`ludo cache build --data {data} --split {args.split} --artifacts {args.artifacts}`'
    )
    try:
        tables = load_tables(args.artifacts, args.split, part)
    except FileNotFoundError as exc:
        hint = (
            '' if 'ludo cache build' in str(exc) else f'\n  (the cache is created by {build_hint})'
        )
        raise _CliError(f'{exc}{hint}', 2) from None  # a missing input, like a missing file
    except ValueError as exc:
        raise _CliError(f'cannot read the {part} tables of split {args.split}: {exc}', 1) from None
    if getattr(args, 'data', None):  # tables of another world would give wrong numbers
        try:
            where = cache_dir(args.artifacts, args.split, part)
            problem = tables_data_problem(tables, args.data, where)
        except (OSError, ValueError) as exc:
            raise _CliError(f'--data {args.data}: {exc}', 2) from None
        if problem:
            raise _CliError(problem, 2)
    return tables


class _CliError(Exception):
    def __init__(self, message: str, code: int):
        super().__init__(message)
        self.code = code


def run_eval(args: argparse.Namespace) -> int:
    if bool(args.policy) == bool(args.method):
        return fail(
            'policy eval',
            'give exactly one of --method {' + ','.join(METHODS) + '} or --policy RUN/',
            EXIT_USAGE,
        )
    if args.episodes < 1:
        return fail('policy eval', f'--episodes must be >= 1, got {args.episodes}', EXIT_USAGE)
    if args.batch_size < 1:
        return fail('policy eval', f'--batch-size must be >= 1, got {args.batch_size}', EXIT_USAGE)
    parts = [p.strip() for p in args.parts.split(',') if p.strip()]
    bad = [p for p in parts if p not in PARTS]
    if bad or not parts:
        return fail(
            'policy eval',
            f'--parts {args.parts!r}: parts must be among {", ".join(PARTS)}',
            EXIT_USAGE,
        )
    try:
        config = env_config_from_args(args)
    except ValueError as exc:
        return fail('policy eval', str(exc), EXIT_USAGE)
    name = args.method or Path(args.policy).name
    results: dict[str, Any] = {}
    try:
        train_tables = _load_part(args, 'train') if args.method in TRAIN_TUNED_NAMES else None
        for part in parts:
            tables = (
                train_tables
                if part == 'train' and train_tables is not None
                else _load_part(args, part)
            )
            results[part] = _eval_part(args, name, part, tables, config, train_tables)
    except _CliError as exc:
        return fail('policy eval', str(exc), exc.code)
    results['config'] = {
        'method': args.method or 'learned',
        'policy': str(args.policy) if args.policy else None,
        'split': args.split,
        'artifacts': str(args.artifacts),
        'data': str(args.data) if args.data else None,
        'episodes': args.episodes,
        'seed': args.seed,
        'return': 'discounted (paper eq. 5)',
        **config.to_dict(),
    }
    print(format_table(name, {p: results[p] for p in parts}))
    if args.json:
        try:
            write_json(Path(args.json), results)
        except OSError as exc:
            return fail('policy eval', f'cannot write {args.json}: {exc}', EXIT_FAILURE)
        print(f'wrote {args.json}')
    return 0


def _eval_part(
    args: argparse.Namespace, name: str, part: str, tables: Any, config: Any, train_tables: Any
) -> dict[str, Any]:
    """The summary of ``args.episodes`` episodes of the method or policy on one part's tables
    (a policy that cannot be built or run is a failure of that part: _CliError, exit 1)."""
    from ludo_policy.evaluate import evaluate

    try:
        if args.policy:
            policy, extra = load_run_policy(args.policy, tables)
        else:
            policy, extra = build_policy(args.method, tables, config, train_tables, seed=args.seed)
        started = time.perf_counter()
        result = evaluate(
            policy,
            tables,
            config,
            episodes=args.episodes,
            seed=args.seed,
            batch_size=args.batch_size,
            cyclic=True,
            progress=not args.no_progress,
            desc=f'{name} {part}',
        )
    except (ValueError, FileNotFoundError) as exc:
        raise _CliError(f'{part}: {exc}', EXIT_FAILURE) from None
    summary = result.summary()
    summary.update(extra)
    if args.records and result.records is not None:
        summary['records'] = result.records.to_json(tables)
    summary['environments'] = tables.num_envs
    summary['seconds'] = round(time.perf_counter() - started, 3)
    return summary


def format_table(method: str, per_part: dict[str, dict[str, Any]]) -> str:
    def num(v: Any, fmt: str) -> str:
        return '-' if v is None else format(v, fmt)

    width = max(8, len(method))
    lines = [
        f'{"method":<{width}} {"part":<5} {"return":>8} {"recognition":>11} {"distance":>8} '
        f'{"episodes":>8} {"counted":>7} {"oob":>5} {"strict_reco":>11}'
    ]
    for part, s in per_part.items():
        lines.append(
            f'{method:<{width}} {part:<5} {num(s["return"], ".4f"):>8} '
            f'{num(s["recognition_rate"], ".4f"):>11} {num(s["distance"], ".3f"):>8} '
            f'{s["episodes"]:>8} {s["counted"]:>7} {s["out_of_bounds"]:>5} '
            f'{num(s.get("strict_recognition_rate"), ".4f"):>11}'
        )
    return '\n'.join(lines)


def write_json(path: Path, payload: dict[str, Any]) -> None:
    """Atomic write (a crash never leaves a half-written results file)."""
    atomic_write(path, json.dumps(payload, indent=2, sort_keys=True) + '\n')
