import pytest
from submitit.core import submission
from submitit.slurm.test_slurm import mocked_slurm

from experiments import launch as L


def test_local_jobs_run_as_processes_and_a_failure_names_its_job(tmp_path, capsys):
    how = L.Launch("local", jobs=2, folder=str(tmp_path / "logs"))
    ok = L.Job("recipes", ("recipes",))
    assert L.launch([ok, ok], how, poll_s=0.1) == [0, 0]
    assert "[2/2] recipes: python -m dreamjax recipes" in capsys.readouterr().out
    bad = L.Job("no model", ("learn", "--model", str(tmp_path / "missing"), "--out", str(tmp_path / "o")))
    with pytest.raises(L.LaunchError, match=r"1 of 2 jobs failed(.|\n)*no model \(log .*\.err\): error: .*missing"):
        L.launch([ok, bad], how, poll_s=0.1)


def test_slurm_jobs_go_out_as_one_array_with_the_options_and_run_the_stage(tmp_path):
    how = L.Launch("slurm", jobs=2, slurm=L.parse_slurm("partition=gpu,time=240,gpus=1,account=robots"),
                   folder=str(tmp_path / "logs"))
    jobs = [L.Job("recipes", ("recipes",)), L.Job("list again", ("recipes",)), L.Job("third", ("recipes",))]
    with mocked_slurm() as mock:
        submitted = L.submit(jobs, how, progress=False)
        assert [j.job_id for j in submitted] == ["12_0", "12_1", "12_2"]
        script = open(submitted[0].paths.submission_file).read()
        for line in ("#SBATCH --array=0-2%2", "#SBATCH --partition=gpu", "#SBATCH --time=240",
                     "#SBATCH --gpus-per-node=1", "#SBATCH --account=robots"):
            assert line in script, line
        for job in submitted:  # what each array task does on its node
            with mock.job_context(job.job_id):
                submission.process_job(job.paths.folder)
        assert L.wait(jobs, submitted) == [0, 0, 0]


def test_launch_settings_are_checked():
    with pytest.raises(ValueError, match="--launcher must be one of local, slurm"):
        L.Launch("cloud")
    with pytest.raises(ValueError, match="--slurm options need --launcher slurm"):
        L.Launch("local", slurm={"partition": "gpu"})
    with pytest.raises(ValueError, match="key=value pairs"):
        L.parse_slurm("partition")
    assert L.parse_slurm("time=60, qos=low") == {"time": 60, "qos": "low"}


def test_a_task_of_a_multi_task_slurm_job_joins_the_others_first(monkeypatch):
    import jax

    calls = []
    monkeypatch.setattr(jax.distributed, "initialize", lambda: calls.append("init"))
    monkeypatch.setenv("SLURM_NTASKS", "2")
    assert L.run_stage(("recipes",)) == 0 and calls == ["init"]
    monkeypatch.setenv("SLURM_NTASKS", "1")
    assert L.run_stage(("recipes",)) == 0 and calls == ["init"]
