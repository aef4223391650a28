"""``python -m sb3_d4td3.experiments plot|evaluate ...``: the paper's Experiment 1 figure and Experiment 2 table."""

from __future__ import annotations

import argparse
import sys


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m sb3_d4td3.experiments", description=__doc__)
    commands = parser.add_subparsers(dest="command", required=True)
    for name, text in (
        ("plot", "Experiment 1: learning curves (test-episode reward vs updates) from the runs' test_episodes.csv"),
        ("evaluate", "Experiment 2: saved agents on the same fixed-seed episodes, as the paper's Table 2"),
    ):
        sub = commands.add_parser(name, help=text, description=text)
        sub.add_argument("-f", "--folder", default="logs", help="the zoo's log folder (default: logs)")
        sub.add_argument("--env", required=True, help="environment id, e.g. L2MWalkAround-v0")
        sub.add_argument("--algos", nargs="+", default=None, help="algorithms (default: all with runs of --env)")
        sub.add_argument("-o", "--output", default=None, help="output file (default: in the log folder)")
    plot = commands.choices["plot"]
    plot.add_argument("--x", default="updates", choices=["updates", "timesteps"], help="x axis")
    plot.add_argument("--y", default="reward", choices=["reward", "steps"], help="y axis")
    plot.add_argument("--smooth", type=int, default=1, help="moving-average window per run (default 1: none)")
    evaluate = commands.choices["evaluate"]
    evaluate.add_argument("-n", "--n-episodes", type=int, default=50, help="episodes per run (default 50)")
    evaluate.add_argument("--max-steps", type=int, default=2500, help="time limit of an episode (default 2500)")
    evaluate.add_argument("--seed", type=int, default=0, help="episode i is reset with seed + i (default 0)")
    evaluate.add_argument("--load-best", action="store_true", help="evaluate best_model.zip, not the final model")
    evaluate.add_argument("--no-progress", action="store_true", help="no progress bar")
    return parser


def main(argv: list[str] | None = None) -> None:
    """Run the command line.

    :param argv: arguments (default: ``sys.argv[1:]``)
    """
    parser = _parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    try:
        if args.command == "plot":
            from sb3_d4td3.experiments.plot import plot_learning_curves

            path = plot_learning_curves(args.folder, args.env, args.algos, args.output, args.x, args.y, args.smooth)
            print(f"Learning curves saved to {path}")
        else:
            from sb3_d4td3.experiments.evaluate import evaluate_runs

            table, _ = evaluate_runs(
                args.folder,
                args.env,
                args.algos,
                args.n_episodes,
                args.max_steps,
                args.seed,
                args.load_best,
                args.output,
                progress=not args.no_progress,
            )
            print(table)
    except ValueError as error:
        parser.error(str(error))


if __name__ == "__main__":
    main()
