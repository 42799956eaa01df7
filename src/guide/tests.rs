use clap::CommandFactory;

/// `cli.md`: every command's `--help`, as the binary prints it.
fn cli_reference() -> String {
    fn page(command: &mut clap::Command, name: &str, out: &mut String) {
        let help = command.render_long_help().to_string();
        out.push_str(&format!(
            "\n## `{name}`\n\n```text\n{}\n```\n",
            help.trim_end()
        ));
        let subcommands: Vec<clap::Command> = command.get_subcommands().cloned().collect();
        for mut sub in subcommands
            .into_iter()
            .filter(|sub| sub.get_name() != "help")
        {
            let sub_name = format!("{name} {}", sub.get_name());
            page(&mut sub, &sub_name, out);
        }
    }
    let mut out = String::from(
        "# Command-line reference\n\n\
         Every command's `--help`, generated from the command line's definition: a test\n\
         (`cargo test --lib guide`) fails when this page and the binary disagree, and\n\
         `FALCON_UPDATE_GUIDE=1 cargo test --lib guide` writes it again.\n",
    );
    let mut command = crate::app::Cli::command();
    command.build();
    page(&mut command, "falcon-companion", &mut out);
    out
}

#[test]
fn the_cli_reference_is_the_command_line_s_own_help() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/src/guide/cli.md");
    let generated = cli_reference();
    if std::env::var_os("FALCON_UPDATE_GUIDE").is_some() {
        std::fs::write(path, &generated).unwrap();
    }
    let written = std::fs::read_to_string(path).unwrap_or_default();
    assert!(
        written == generated,
        "src/guide/cli.md is not the command line's help: run \
         FALCON_UPDATE_GUIDE=1 cargo test --lib guide"
    );
}

/// Every relative link of the README and the guide, `[text](path)` or `[text](path#part)`.
fn relative_links(text: &str) -> Vec<&str> {
    text.match_indices("](")
        .filter_map(|(at, _)| {
            let rest = &text[at + 2..];
            let target = &rest[..rest.find(')')?];
            let path = target.split('#').next().unwrap_or_default();
            (!path.is_empty() && !path.contains("://")).then_some(path)
        })
        .collect()
}

#[test]
fn every_link_of_the_readme_and_the_guide_is_a_file_of_the_repository() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut pages = vec![root.join("README.md")];
    for entry in std::fs::read_dir(root.join("src/guide")).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "md") {
            pages.push(path);
        }
    }
    let mut links = 0;
    for page in &pages {
        let text = std::fs::read_to_string(page).unwrap();
        for link in relative_links(&text) {
            let target = page.parent().unwrap().join(link);
            assert!(target.exists(), "{}: {link} is not there", page.display());
            let inside = target.canonicalize().unwrap().starts_with(root);
            assert!(
                inside,
                "{}: {link} leads out of the repository",
                page.display()
            );
            links += 1;
        }
    }
    assert!(links >= 10, "{links} links in {pages:?}");
}
